"""The types the encoder and every object source share: what an episode's start tells a source (`EpisodeStart`),
one frame and its backbone features (`FrameInput`), the object-source protocol (`ObjectSource`), and the stage
timer. Below the encoder, the sources and the trackers, so none of them reaches up into another.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import torch


@dataclass
class EpisodeStart:
    """What an object source needs to know about an episode before its first frame."""

    task: str
    active: np.ndarray
    """(K,) bool: the entities this episode's task involves; the others stay invalid slots."""
    boxes: np.ndarray | None = None
    """(K, 4) pixel x0, y0, x1, y1 hand-annotated first-frame boxes (NaN rows: not annotated), or None to detect."""


@dataclass
class FrameInput:
    """One frame and what comes with it."""

    image: np.ndarray  # (H, W, 3) uint8 RGB
    patches: torch.Tensor  # (gh, gw, D) backbone features of this frame
    extras: dict[str, Any] = field(default_factory=dict)
    """Source-specific data (for example the simulator state for simulator masks)."""


class ObjectSource(Protocol):
    """Produces the K object masks of every frame of an episode, and the frame's part candidates."""

    def prepare(self, frames: np.ndarray) -> None:
        """Called with each batch of frames before they are encoded one by one (batch model calls here)."""

    def start(self, frame: FrameInput, episode: EpisodeStart) -> tuple[torch.Tensor, torch.Tensor]:
        """First frame: (K, H, W) bool masks and (K,) bool validity."""

    def follow(self, frame: FrameInput) -> tuple[torch.Tensor, torch.Tensor]:
        """Every later frame, in order."""

    def part_candidates(self, frame: FrameInput, object_masks: torch.Tensor, object_valid: torch.Tensor) -> torch.Tensor:
        """(N, H, W) bool masks from which the parts of this frame's objects are chosen; called after `start` or
        `follow` with what it returned, the objects' (K, H, W) bool masks and (K,) bool validity."""

    def fork(self) -> "ObjectSource":
        """A source over the same models whose episode state is its own: another environment's, stepped in
        lockstep with this one (each frame's `prepare`, `start` or `follow` and `part_candidates` run together)."""


class StageTimer:
    """Wall time per pipeline stage, for the end-of-run summary and the benchmark."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    def __call__(self, stage: str):
        timer = self

        class _Span:
            def __enter__(self):
                self.start = time.perf_counter()

            def __exit__(self, *exc):
                timer.seconds[stage] += time.perf_counter() - self.start

        return _Span()
