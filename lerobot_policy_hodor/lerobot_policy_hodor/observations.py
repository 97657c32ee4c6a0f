"""Slot trees of raw LeRobot observations, computed online by the encoder that made the cache.

`hodor_pre.online.OnlineEncoder` encodes one camera; a policy reading several cameras gets one per camera,
each rebuilt from the cache's EncoderRecord restricted to its camera (precompute, too, encodes each camera's
episode on its own). The models are loaded once, by the first camera's, and the others use them.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from hodor_pre.online import OnlineEncoder
from hodor_schemas import EncoderRecord, HodorError, SlotTree


class ObservationEncoder:
    """The cameras of B environments' observations, frame after frame, as slot trees."""

    def __init__(self, record: EncoderRecord, cameras: tuple[str, ...], device: str, read_objects: tuple[bool, ...]) -> None:
        """cameras: the keys the policy reads; read_objects: PolicyConfig.object_slots_read (the slots to encode)."""
        if record.config.get("masks") == "simulator":
            raise HodorError(
                "this policy's cache took its masks from a simulator's state, which LeRobot observations do not carry: "
                "evaluate it with `hodor eval --env kitchen`, or train on a cache made with --preset paper"
            )
        self.encoders: dict[str, OnlineEncoder] = {}
        for cam in cameras:
            first = next(iter(self.encoders.values()), None)
            self.encoders[cam] = OnlineEncoder(replace(record, cameras=(cam,)), device, read_objects, models_of=first)
        self._started = False

    def reset(self) -> None:
        """The next observations are their episodes' first frames."""
        self._started = False

    def encode(self, batch: dict) -> dict[str, SlotTree]:
        """{camera: tree} of B environments' observations, the trees' fields with a leading B: `batch[camera]`
        (B, 3, H, W) float in [0, 1], `batch["task"]` their texts. Each environment keeps its own tracks."""
        missing = [cam for cam in self.encoders if cam not in batch]
        if missing:
            have = sorted(k for k in batch if k.startswith("observation.images.")) or ["none"]
            raise HodorError(f"the observation has no {', '.join(missing)} (its cameras: {', '.join(have)}), which this policy "
                             "reads: give the cameras the policy was trained on, renamed to its keys where they differ "
                             "(lerobot-eval's --rename_map)")
        trees = {}
        for cam, encoder in self.encoders.items():
            frames = to_frames(batch[cam], cam)  # (B, H, W, 3)
            tasks = [None] * len(frames) if self._started else tasks_of(batch, len(frames))
            trees[cam] = SlotTree.stack([tree[cam] for tree in encoder.encode(frames, tasks)])
        self._started = True
        return trees


def to_frames(images: torch.Tensor, camera: str) -> np.ndarray:
    """(B, 3, H, W) float in [0, 1] -> (B, H, W, 3) uint8, the frames precompute decoded (LeRobot's float frames
    are the uint8 ones divided by 255, so this is exact)."""
    if images.ndim != 4 or images.shape[1] != 3:
        raise HodorError(f"{camera}: expected (B, 3, H, W) frames, got shape {tuple(images.shape)}")
    return (images.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()  # (B, H, W, 3)


def tasks_of(batch: dict, count: int) -> list[str]:
    """The task text of each of the batch's `count` observations (LeRobot gives a list, one per environment)."""
    task = batch.get("task", "")
    tasks = [task] * count if isinstance(task, str) else list(task)
    if len(tasks) != count:
        raise HodorError(f"the batch has {count} observations but {len(tasks)} task texts: give one task per environment")
    return tasks
