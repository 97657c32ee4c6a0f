"""The processors of a hodor policy: LeRobot's default steps (rename for --rename_map, batch dimension, device,
normaliser; unnormaliser, back to the CPU), the normalisers being identities.

The model normalises state and actions with the cache's statistics itself, exactly as `hodor train` does, and
returns actions in the dataset's units: LeRobot's dataset statistics would be a second, different normalisation.
The normaliser steps are there, empty (HodorConfig.normalization_mapping), because lerobot-train configures them
by name when it resumes a run or starts from --policy.path.
"""

from __future__ import annotations

from typing import Any

from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.factory import make_default_pre_post_processors

from .configuration_hodor import HodorConfig


def make_hodor_pre_post_processors(config: HodorConfig, dataset_stats: Any = None) -> tuple[PolicyProcessorPipeline, PolicyProcessorPipeline]:
    """(pre-processor, post-processor); `dataset_stats` reach only the identity normalisers."""
    return make_default_pre_post_processors(config, dataset_stats)
