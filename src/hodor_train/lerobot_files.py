"""What makes a checkpoint folder a LeRobot policy folder as well, so that `lerobot-train` / `lerobot-eval
--policy.path=RUN/checkpoints/last` load a `hodor train` checkpoint through the `lerobot_policy_hodor` plugin.

LeRobot reads three things from such a folder: the policy type in config.json (`"type": "hodor"`, which picks
the plugin's config class), and the two processor pipelines. A hodor policy normalises state and actions itself,
with the cache's statistics, so its pipelines are LeRobot's default steps with identity normalisers (no feature
mapped to a normalisation mode). They are kept here as the JSON that LeRobot's `PolicyProcessorPipeline` writes,
so that writing a checkpoint needs no LeRobot import; the plugin builds its own pipelines from these same configs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hodor_schemas.files import write_json_atomic

LEROBOT_TYPE = "hodor"
"""The `--policy.type` of the plugin: LeRobot's config.json key `type`."""

_DEVICE = {"registry_name": "device_processor", "config": {"device": "cpu", "float_dtype": None}}
_IDENTITY = {"eps": 1e-8, "features": {}, "norm_map": {}}

PREPROCESSOR: dict[str, Any] = {
    "name": "policy_preprocessor",
    "steps": [
        {"registry_name": "rename_observations_processor", "config": {"rename_map": {}}},
        {"registry_name": "to_batch_processor", "config": {}},
        _DEVICE,
        {"registry_name": "normalizer_processor", "config": _IDENTITY},
    ],
}
"""LeRobot's default pre-processor (rename for --rename_map, batch dimension, device, normaliser), identity normaliser.
The device is the CPU's; LeRobot's scripts set the policy's when they load it."""

POSTPROCESSOR: dict[str, Any] = {
    "name": "policy_postprocessor",
    "steps": [{"registry_name": "unnormalizer_processor", "config": _IDENTITY}, _DEVICE],
}
"""LeRobot's default post-processor: identity unnormaliser, then the actions back on the CPU."""

PROCESSOR_FILES = {"policy_preprocessor.json": PREPROCESSOR, "policy_postprocessor.json": POSTPROCESSOR}
"""The file names LeRobot's `make_pre_post_processors(config, pretrained_path=...)` reads."""


def write_processors(folder: Path) -> None:
    """Write the processor files into a checkpoint folder."""
    for name, pipeline in PROCESSOR_FILES.items():
        write_json_atomic(folder / name, pipeline)
