"""The Franka Kitchen of `hodor eval` as a LeRobot environment, `--env.type=hodor_kitchen`, for lerobot-eval.

LeRobot's scripts import this package at start-up (they import every installed `lerobot_env_*` distribution),
which registers the config. The kitchen follows the checkpoint's recording (`env_config`); `gym_env` steps it.
"""

from lerobot_policy_hodor.errors import install_error_hook

from .env_config import HodorKitchenEnv

install_error_hook("env", HodorKitchenEnv)

__all__ = ["HodorKitchenEnv"]
