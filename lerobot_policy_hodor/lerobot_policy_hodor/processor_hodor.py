"""The processors of a hodor policy: LeRobot's default steps (rename for --rename_map, batch dimension, device,
normaliser; unnormaliser, back to the CPU), the normalisers being identities.

The model normalises state and actions with the cache's statistics itself, exactly as `hodor train` does, and
returns actions in the dataset's units: LeRobot's dataset statistics would be a second, different normalisation.
The normaliser steps are there, empty, because lerobot-train configures them by name when it resumes a run or
starts from --policy.path. The pipelines are built from the configs that `hodor train` writes into its
checkpoints (hodor_train.lerobot_files), so both kinds of checkpoint carry the same processors.
"""

from __future__ import annotations

from typing import Any

from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action

from hodor_train.lerobot_files import POSTPROCESSOR, PREPROCESSOR

from .configuration_hodor import HodorConfig


def make_hodor_pre_post_processors(config: HodorConfig, dataset_stats: Any = None) -> tuple[PolicyProcessorPipeline, PolicyProcessorPipeline]:
    """(pre-processor, post-processor) on `config.device`; `dataset_stats` are not used (see above)."""
    pre = PolicyProcessorPipeline.from_config(PREPROCESSOR, overrides={"device_processor": {"device": config.device}})
    post = PolicyProcessorPipeline.from_config(POSTPROCESSOR, to_transition=policy_action_to_transition, to_output=transition_to_policy_action)
    return pre, post
