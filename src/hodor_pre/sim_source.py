"""Object and part masks from the simulator (the `offline` preset), for simulator recordings (see simulators.py).

Every frame of such a dataset stores the full physics state (`STATE_KEY`); re-rendering it with segmentation
on gives exact object and part masks, where the paper's simulated experiments used hand-annotated object
locations. Which geometry makes up an object and its parts is the simulator's business (its `MaskRenderer`);
the part rules then choose among the parts as they choose among SAM's masks. Nothing is tracked: a frame's
masks depend on that frame's state alone, so an object out of view or hidden is an invalid slot on exactly
the frames where it cannot be seen.
"""

from __future__ import annotations

import numpy as np
import torch

from .source_types import EpisodeStart, FrameInput, StageTimer
from .simulators import STATE_KEY, MaskRenderer


class SimulatorSource:
    def __init__(self, masks: MaskRenderer, timer: StageTimer | None = None):
        """masks: the simulator's masks of the cache's entities, same camera and size as the frames."""
        self.masks = masks
        self.timer = timer or StageTimer()
        self.missing: list[str] = []
        self._active = torch.zeros(len(masks.objects), dtype=torch.bool)
        self._parts = torch.zeros((0, 1, 1), dtype=torch.bool)

    def prepare(self, frames: np.ndarray) -> None:
        pass

    def fork(self) -> "SimulatorSource":
        # The renderer sets each frame's state before it renders, so episodes in lockstep can share it.
        return SimulatorSource(self.masks, self.timer)

    def start(self, frame: FrameInput, episode: EpisodeStart):
        self._active = torch.as_tensor(episode.active, dtype=torch.bool)
        masks, valid = self.follow(frame)
        self.missing = [name for name, a, v in zip(self.masks.objects, episode.active, valid.tolist()) if a and not v]
        return masks, valid

    def follow(self, frame: FrameInput):
        with self.timer("sim_masks"):
            objects, parts = self.masks.render(frame.extras[STATE_KEY])
        objects = torch.from_numpy(objects) & self._active[:, None, None]
        self._parts = torch.from_numpy(parts)
        return objects, objects.flatten(1).any(1)

    def part_candidates(self, frame: FrameInput, object_masks: torch.Tensor, object_valid: torch.Tensor) -> torch.Tensor:
        return self._parts  # the simulator's parts of this frame's objects, whatever their masks
