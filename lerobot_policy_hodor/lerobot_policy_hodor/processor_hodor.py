"""The processors of a hodor policy: rename (for lerobot's --rename_map), add the batch dimension and move to the
policy's device; actions go back to the CPU.

There is no normaliser: the model normalises state and actions with the cache's statistics itself, exactly as
`hodor train` does, and returns actions in the dataset's units. LeRobot's dataset statistics would be a second,
different normalisation.
"""

from __future__ import annotations

from typing import Any

from lerobot.processor import AddBatchDimensionProcessorStep, DeviceProcessorStep, PolicyProcessorPipeline, RenameObservationsProcessorStep
from lerobot.processor.factory import make_policy_processor_pipelines

from .configuration_hodor import HodorConfig


def make_hodor_pre_post_processors(config: HodorConfig, dataset_stats: Any = None) -> tuple[PolicyProcessorPipeline, PolicyProcessorPipeline]:
    """(pre-processor, post-processor); `dataset_stats`, which LeRobot passes to every policy, is not used."""
    return make_policy_processor_pipelines(
        input_steps=[RenameObservationsProcessorStep(rename_map={}), AddBatchDimensionProcessorStep(), DeviceProcessorStep(device=config.device)],
        output_steps=[DeviceProcessorStep(device="cpu")],
    )
