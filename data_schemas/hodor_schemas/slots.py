"""The slot-layout table: every per-camera array of a cache, its `SlotTree` field, path, dtype, fill and shape.

This table is the one place that says what a camera's slot tree is made of. The cache layout
(`layout.camera_array_shapes`, `layout.create_cache`), `SlotTree` reading and writing, packing, the levels
a policy reads (`LEVEL_FIELDS`) and the dtypes online trees are rounded to all read it.

A shape is a tuple of dimension names and fixed sizes, resolved by `SlotArray.shape_for` against the sizes
of a cache and camera (`layout.slot_dims`):

    T   frames            K   objects (entities)      P   part slots, K x M
    Ds  scene feature     D   object, part and dense feature      h, w   mask size      gh, gw   patch grid
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

FEATURE_DTYPE = np.float16
BOX_DTYPE = np.float32
PARENT_DTYPE = np.int16

LEVELS = ("scene", "objects", "parts", "dense")
"""Slot-tree levels, in canonical order. `dense` (the patch grid) is stored only with --store-dense."""


@dataclass(frozen=True)
class SlotArray:
    """One per-camera array of the cache: cameras/<camera>/<level>/<name>."""

    field: str
    """The `SlotTree` field that holds it."""
    level: str
    name: str
    dtype: type
    shape: tuple[str | int, ...]
    """Dimension names (see the module docstring) and fixed sizes."""
    fill: int = 0
    """Value of an invalid (or not yet written) slot."""
    drawing: bool = False
    """Stored for drawing only (masks): never a policy input, and read by `read_tree` only when asked."""

    @property
    def path(self) -> str:
        """Path inside a camera's group: `<level>/<name>`."""
        return f"{self.level}/{self.name}"

    @property
    def optional(self) -> bool:
        """Present only in caches that store the dense patch grid."""
        return self.level == "dense"

    @property
    def fill_value(self) -> Any:
        """`fill` as a Python scalar of the array's dtype (what zarr takes as fill_value)."""
        return np.array(self.fill, dtype=self.dtype).item()

    def shape_for(self, dims: Mapping[str, int]) -> tuple[int, ...]:
        """The concrete shape, given the size of every dimension name."""
        return tuple(d if isinstance(d, int) else int(dims[d]) for d in self.shape)


SLOT_ARRAYS: tuple[SlotArray, ...] = (
    SlotArray("scene_feature", "scene", "feature", FEATURE_DTYPE, ("T", "Ds")),
    SlotArray("scene_box", "scene", "box", BOX_DTYPE, ("T", 4)),
    SlotArray("object_feature", "objects", "feature", FEATURE_DTYPE, ("T", "K", "D")),
    SlotArray("object_box", "objects", "box", BOX_DTYPE, ("T", "K", 4)),
    SlotArray("object_valid", "objects", "valid", np.bool_, ("T", "K")),
    SlotArray("object_mask", "objects", "mask", np.bool_, ("T", "K", "h", "w"), drawing=True),
    SlotArray("part_feature", "parts", "feature", FEATURE_DTYPE, ("T", "P", "D")),
    SlotArray("part_box", "parts", "box", BOX_DTYPE, ("T", "P", 4)),
    SlotArray("part_valid", "parts", "valid", np.bool_, ("T", "P")),
    SlotArray("part_parent", "parts", "parent", PARENT_DTYPE, ("T", "P"), fill=-1),
    SlotArray("part_mask", "parts", "mask", np.bool_, ("T", "P", "h", "w"), drawing=True),
    SlotArray("dense_feature", "dense", "feature", FEATURE_DTYPE, ("T", "gh", "gw", "D")),
)
"""Every per-camera array, in canonical order (levels in LEVELS order)."""

SLOT_FIELDS: dict[str, SlotArray] = {a.field: a for a in SLOT_ARRAYS}
"""`SlotTree` field name -> its array."""

LEVEL_FIELDS: dict[str, tuple[str, ...]] = {
    level: tuple(a.field for a in SLOT_ARRAYS if a.level == level and not a.drawing) for level in LEVELS
}
"""The `SlotTree` fields a policy reads for each level (everything but the masks)."""


def level_arrays(level: str) -> tuple[SlotArray, ...]:
    """The arrays of one level, in table order."""
    return tuple(a for a in SLOT_ARRAYS if a.level == level)


def camera_group(camera: str) -> str:
    """Path of a camera's group in the cache: `cameras/<camera>`."""
    return f"cameras/{camera}"


def array_path(camera: str, level: str, name: str) -> str:
    """Path of a per-camera array in the cache: `cameras/<camera>/<level>/<name>`."""
    return f"{camera_group(camera)}/{level}/{name}"


def field_path(camera: str, field: str) -> str:
    """Path in the cache of the array that holds a `SlotTree` field, for example
    `field_path("observation.images.top", "object_valid")` -> `cameras/observation.images.top/objects/valid`."""
    a = SLOT_FIELDS[field]
    return array_path(camera, a.level, a.name)
