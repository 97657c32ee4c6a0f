"""The HODOR slot-tree cache schema: layout, versions and validation, shared by precompute and training."""

from .devices import resolve_device
from .errors import CacheError, HodorError
from .layout import (
    SCHEMA_VERSION,
    CacheSpec,
    CameraSpec,
    FrameData,
    camera_array_shapes,
    create_cache,
    episode_rows,
    open_cache,
    spec_from_cache,
    to_jsonable,
)
from .packing import pack_cache
from .tree import SlotTree, read_tree, write_tree

__all__ = [
    "SCHEMA_VERSION", "CacheError", "HodorError", "CacheSpec", "CameraSpec", "FrameData", "SlotTree", "camera_array_shapes",
    "create_cache", "episode_rows", "open_cache", "pack_cache", "read_tree", "resolve_device", "spec_from_cache", "to_jsonable", "write_tree",
]
