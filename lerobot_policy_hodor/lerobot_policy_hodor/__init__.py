"""HODOR as a LeRobot policy, `--policy.type=hodor`: hodor_train's model, trained by lerobot-train from the
slot trees of a `hodor precompute` cache, acting from raw observations through the cache's online encoder.

LeRobot imports this package at start-up (it imports every installed `lerobot_policy_*` distribution), which
registers the config; LeRobot finds `modeling_hodor.HodorPolicy` and `processor_hodor` by their names.
"""

from .configuration_hodor import HodorConfig
from .errors import install_error_hook

install_error_hook("policy", HodorConfig)

__all__ = ["HodorConfig"]
