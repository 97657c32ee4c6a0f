"""`SlotTree`: one camera's slot tree, as the encoder produces it and the policy reads it.

The same container carries one frame (no leading dimension) or a run of frames (a leading T), so the
online encoder, the cache writer and the policy's `select_action` share a single definition.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import zarr

from .integrity import every_chunk
from .slots import SLOT_ARRAYS, camera_group


@dataclass
class SlotTree:
    scene_feature: np.ndarray  # (..., Ds)
    scene_box: np.ndarray  # (..., 4)
    object_feature: np.ndarray  # (..., K, D)
    object_box: np.ndarray  # (..., K, 4)
    object_valid: np.ndarray  # (..., K) bool
    part_feature: np.ndarray  # (..., P, D), P = K x M
    part_box: np.ndarray  # (..., P, 4)
    part_valid: np.ndarray  # (..., P) bool
    part_parent: np.ndarray  # (..., P) int, object index of each valid part, -1 where invalid
    object_mask: np.ndarray | None = None  # (..., K, h, w) bool, at the cache's mask size
    part_mask: np.ndarray | None = None  # (..., P, h, w) bool
    dense_feature: np.ndarray | None = None  # (..., gh, gw, D)

    def frame(self, t: int) -> "SlotTree":
        """The tree of frame t of a run of frames."""
        return SlotTree(**{f.name: None if getattr(self, f.name) is None else getattr(self, f.name)[t] for f in fields(self)})

    @staticmethod
    def stack(trees: list["SlotTree"]) -> "SlotTree":
        """Stack single-frame trees into a run of frames (T leading)."""
        out = {}
        for f in fields(SlotTree):
            values = [getattr(t, f.name) for t in trees]
            out[f.name] = None if any(v is None for v in values) else np.stack(values)
        return SlotTree(**out)


def write_tree(root: zarr.Group, camera: str, rows: slice, tree: SlotTree) -> None:
    """Write a run of frames' trees into rows of a camera's arrays (shapes are checked by zarr)."""
    group = root[camera_group(camera)]
    for a in SLOT_ARRAYS:
        value = getattr(tree, a.field)
        if value is None:
            if a.optional and a.level in group:
                raise ValueError(f"this cache stores {a.level} features: the tree must carry {a.field}")
            continue
        if a.optional and a.level not in group:
            continue
        every_chunk(group[a.path])[rows] = np.asarray(value).astype(a.dtype, copy=False)


def read_tree(root: zarr.Group, camera: str, rows: slice = slice(None), masks: bool = False) -> SlotTree:
    """Read a run of frames' trees (masks only when asked: they are the largest arrays)."""
    group = root[camera_group(camera)]
    values = {}
    for a in SLOT_ARRAYS:
        wanted = masks or not a.drawing
        values[a.field] = group[a.path][rows] if wanted and a.path in group else None
    return SlotTree(**values)
