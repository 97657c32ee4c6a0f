"""Recordings that store a simulator state with every frame: frames and masks re-rendered from those states.

A simulator that records LeRobot datasets (the Franka Kitchen of `hodor sim record`, or any other) stores the
full physics state of every frame in the column `STATE_KEY` and can render any stored state again: the camera
frame exactly as it was seen, and exact object and part masks from its segmentation. The `offline` preset uses
both (`masks = simulator`, `frames = render`). This module defines what the encoder needs from such a
simulator (`Replay`) and finds the simulator by name among the installed ones: a package registers its
simulator as an entry point in the group `hodor.simulators`, named as its recordings name themselves
(`"env"` in the recording's record), pointing to a class with the `Replay` interface. The encoder so never
imports a simulator package.
"""

from __future__ import annotations

from functools import cache
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from hodor_schemas import HodorError

ENTRY_POINT_GROUP = "hodor.simulators"
STATE_KEY = "sim.state"
"""The dataset column holding each frame's physics state, and the key under which a frame's state reaches the
encoder (`FrameInput.extras`) online."""
PRIVILEGED_KEY = "sim.privileged"
"""The dataset column of what the simulator knows and a camera must find out (the kitchen's furniture offset,
then the task's target relative to the hand), copied into the cache as `frames/privileged`: the input of the
oracle policy. Not an `observation.*` feature, so that no LeRobot policy trained on the dataset reads it unasked."""


class FrameRenderer(Protocol):
    def render(self, state: np.ndarray) -> np.ndarray:
        """Physics state -> (H, W, 3) uint8 RGB frame, as the simulator's camera saw it while recording."""


class MaskRenderer(Protocol):
    objects: list[str]
    """The entities masked, in slot order (K)."""

    def render(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Physics state -> object masks (K, H, W) bool and part masks (N, H, W) bool (each part inside its object)."""


class Replay(Protocol):
    """One recording's simulator, able to render its stored states. Built from the recording's record."""

    @classmethod
    def read_recording(cls, root: Path) -> dict[str, Any] | None:
        """The record a recording of this simulator keeps in its dataset folder (with `"env"` naming the
        simulator, `"camera_key"` the dataset camera it renders), or None for a dataset it did not record."""

    def __init__(self, record: dict[str, Any]) -> None: ...

    camera_key: str
    """The dataset camera whose frames `frames()` renders."""
    provenance: dict[str, Any]
    """What renders the masks (simulator and versions), recorded with the cache's models."""

    def all_objects(self) -> list[str]:
        """Every object it can mask, in a fixed order: the slots of `--objects all` (no task conditioning)."""

    def frames(self) -> FrameRenderer: ...

    def masks(self, entities: list[str]) -> MaskRenderer: ...


@cache
def simulators() -> dict[str, type]:
    """Installed simulators by name (the entry points of ENTRY_POINT_GROUP)."""
    return {ep.name: ep.load() for ep in entry_points(group=ENTRY_POINT_GROUP)}


def find_recording(root: str | Path) -> dict[str, Any] | None:
    """The simulator record of a dataset folder, or None when no installed simulator recorded it."""
    for simulator in simulators().values():
        record = simulator.read_recording(Path(root))
        if record is not None:
            return record
    return None


def open_replay(record: dict[str, Any]) -> Replay:
    """The simulator that made a recording, built from the recording's record."""
    name = record.get("env")
    installed = simulators()
    if name not in installed:
        known = ", ".join(installed) or "none"
        raise HodorError(f"the recording was made by simulator {name!r}, which is not installed (installed: {known}): install its package")
    return installed[name](record)
