"""`EncoderRecord`: what made a cache's slot trees, written by precompute, carried by every checkpoint, read by
the online encoder so that evaluation computes the trees exactly as training saw them.

In a cache the record's fields are root attributes (beside the fingerprint, episode tasks and the like); in a
checkpoint's config.json they are the `encoder` object. Both are plain JSON, so caches and checkpoints written
before this class existed load through `from_dict` unchanged.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

from .errors import HodorError
from .cache_layout import SCHEMA_VERSION, to_jsonable


@dataclass(frozen=True)
class EncoderRecord:
    config: dict[str, Any]
    """The resolved precompute settings (`hodor_pre.precompute_config.PrecomputeConfig.to_dict()`): preset, models by id,
    input size, tracker, part rules, masks and frames sources, seed."""
    models: dict[str, dict[str, Any]]
    """Role (`backbone`, `sam`, `detector`, `masks`) -> provenance: id plus revision or checksum (the detector's
    also the box threshold it applied)."""
    entities: tuple[str, ...]
    """Object names in slot order."""
    cameras: tuple[str, ...]
    """Dataset camera keys, in cache order."""
    max_parts: int
    """M: part slots per object."""
    mask_size: tuple[int, int]
    """(h, w) of the stored masks."""
    feature_dims: dict[str, dict[str, Any]]
    """Camera -> {scene, slot, image_size, input_size, dense_grid}."""
    objects_mode: str = "task"
    """`task` (entities named from each task's text), `named` (--objects a,b) or `all` (no task conditioning)."""
    preset: str | None = None
    for_results: bool = False
    """False when any model that shaped the slots was randomly initialised (tiny-random)."""
    dataset: dict[str, Any] | None = None
    """The dataset the cache was made from (repo id, root, version)."""
    simulator: dict[str, Any] | None = None
    """For simulator recordings: the recording's own record (simulator name, camera, image size, task), from
    which evaluation renders exactly the frames and masks training saw; None for other datasets."""
    task_entities: dict[str, tuple[str, ...]] | None = None
    """With `objects_mode` `task`: each task text of the dataset -> the entities named from it. The online encoder
    reuses these instead of naming them again (an LLM need not load, nor answer otherwise than it did)."""
    schema_version: int = SCHEMA_VERSION

    def input_size_of(self, camera: str) -> tuple[int, int] | None:
        """(h, w) the backbone saw the camera's frames at: as recorded per camera, or in older records the config's
        (h, w); None where neither is known."""
        size = (self.feature_dims.get(camera) or {}).get("input_size") or self.config.get("input_size")
        return tuple(size) if isinstance(size, list | tuple) else None

    @property
    def tracker(self) -> str:
        """The tracker that carried the object masks: `propagate` or `sam2`. Records written before the tracker was a
        choice hold label propagation's settings under `tracker`."""
        tracker = self.config.get("tracker")
        return tracker if isinstance(tracker, str) else "propagate"

    def to_dict(self) -> dict[str, Any]:
        return to_jsonable(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "EncoderRecord":
        """A record from a checkpoint's `encoder` object or a cache's attributes (other keys are ignored). Fields
        an older writer left out or wrote as null take their defaults."""
        known = {f.name: f for f in dataclasses.fields(cls)}
        present = {k: v for k, v in values.items() if k in known and v is not None}
        missing = [name for name, f in known.items() if name not in present and f.default is dataclasses.MISSING]
        if missing:
            raise HodorError(
                f"the encoder record has no {missing[0]!r}: it was not written by hodor precompute (or a checkpoint "
                "trained on such a cache); rebuild the cache with hodor precompute and train again"
            )
        for name in ("entities", "cameras", "mask_size"):
            present[name] = tuple(present[name])
        if "task_entities" in present:
            present["task_entities"] = {task: tuple(names) for task, names in present["task_entities"].items()}
        return cls(**present)
