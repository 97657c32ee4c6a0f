"""`SlotTree`: one camera's slot tree, as the encoder produces it and the policy reads it.

The same container carries one frame (no leading dimension) or a run of frames (a leading T), so the
online encoder, the cache writer and the policy's `select_action` share a single definition.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import zarr

from .layout import BOX_DTYPE, FEATURE_DTYPE, PARENT_DTYPE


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


# Cache array (level, name) for every SlotTree field, and the dtype it is stored in.
TREE_ARRAYS: dict[str, tuple[str, str, type]] = {
    "scene_feature": ("scene", "feature", FEATURE_DTYPE),
    "scene_box": ("scene", "box", BOX_DTYPE),
    "object_feature": ("objects", "feature", FEATURE_DTYPE),
    "object_box": ("objects", "box", BOX_DTYPE),
    "object_valid": ("objects", "valid", np.bool_),
    "object_mask": ("objects", "mask", np.bool_),
    "part_feature": ("parts", "feature", FEATURE_DTYPE),
    "part_box": ("parts", "box", BOX_DTYPE),
    "part_valid": ("parts", "valid", np.bool_),
    "part_parent": ("parts", "parent", PARENT_DTYPE),
    "part_mask": ("parts", "mask", np.bool_),
    "dense_feature": ("dense", "feature", FEATURE_DTYPE),
}


def write_tree(root: zarr.Group, camera: str, rows: slice, tree: SlotTree) -> None:
    """Write a run of frames' trees into rows of a camera's arrays (shapes are checked by zarr)."""
    group = root[f"cameras/{camera}"]
    for name, (level, array, dtype) in TREE_ARRAYS.items():
        value = getattr(tree, name)
        if value is None:
            if level == "dense" and "dense" in group:
                raise ValueError("this cache stores dense features: the tree must carry dense_feature")
            continue
        if level == "dense" and "dense" not in group:
            continue
        group[f"{level}/{array}"][rows] = np.asarray(value).astype(dtype, copy=False)


def read_tree(root: zarr.Group, camera: str, rows: slice = slice(None), masks: bool = False) -> SlotTree:
    """Read a run of frames' trees (masks only when asked: they are the largest arrays)."""
    group = root[f"cameras/{camera}"]
    values = {}
    for name, (level, array, _) in TREE_ARRAYS.items():
        wanted = masks or array != "mask"
        values[name] = group[f"{level}/{array}"][rows] if wanted and f"{level}/{array}" in group else None
    return SlotTree(**values)
