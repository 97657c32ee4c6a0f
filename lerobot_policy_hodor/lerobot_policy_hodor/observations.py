"""Slot trees of raw LeRobot observations, computed online by the encoder that made the cache.

`hodor_pre.online.OnlineEncoder` encodes one camera; a policy reading several cameras gets one per camera,
each rebuilt from the cache's EncoderRecord restricted to its camera (precompute, too, encodes each camera's
episode on its own). Its models are loaded once per camera.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from hodor_pre.online import OnlineEncoder
from hodor_schemas import EncoderRecord, HodorError, SlotTree


class ObservationEncoder:
    """The cameras of one episode's observations, frame after frame, as slot trees."""

    def __init__(self, record: EncoderRecord, cameras: tuple[str, ...], device: str, read_objects: tuple[bool, ...]) -> None:
        """cameras: the keys the policy reads; read_objects: PolicyConfig.object_slots_read (the slots to encode)."""
        if record.config.get("masks") == "simulator":
            raise HodorError(
                "this policy's cache took its masks from a simulator's state, which LeRobot observations do not carry: "
                "evaluate it with `hodor eval --env kitchen`, or train on a cache made with --preset paper"
            )
        self.encoders = {cam: OnlineEncoder(replace(record, cameras=(cam,)), device=device, read_objects=read_objects) for cam in cameras}
        self._started = False

    def reset(self) -> None:
        """The next observation is an episode's first frame."""
        self._started = False

    def encode(self, batch: dict) -> dict[str, SlotTree]:
        """{camera: tree} of one observation: `batch[camera]` (1, 3, H, W) float in [0, 1], `batch["task"]` its text."""
        trees = {}
        for cam, encoder in self.encoders.items():
            frame = to_frame(batch[cam], cam)
            trees.update(encoder.step(frame) if self._started else encoder.reset(frame, task_of(batch)))
        self._started = True
        return trees


def to_frame(image: torch.Tensor, camera: str) -> np.ndarray:
    """(1, 3, H, W) float in [0, 1] -> (H, W, 3) uint8, the frames precompute decoded (LeRobot's float frames are
    the uint8 ones divided by 255, so this is exact)."""
    if image.ndim != 4 or image.shape[0] != 1 or image.shape[1] != 3:
        raise HodorError(
            f"{camera}: expected one (1, 3, H, W) frame, got shape {tuple(image.shape)}; "
            "the online encoder follows one episode: run one environment per policy"
        )
    return (image[0].clamp(0, 1) * 255).round().to(torch.uint8).permute(1, 2, 0).cpu().numpy()  # (H, W, 3)


def task_of(batch: dict) -> str:
    """The observation's task text (LeRobot's batch gives a list of one)."""
    task = batch.get("task", "")
    return task[0] if isinstance(task, (list, tuple)) else task
