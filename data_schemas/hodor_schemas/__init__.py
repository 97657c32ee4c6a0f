"""The HODOR slot-tree cache schema, shared by precompute and training: the slot-layout table (slots), the
cache layout, versions and validation (layout), packing, SlotTree, where a cache lives (storage: a local path or an
fsspec URL); plus atomic output files and --device."""

from .devices import resolve_device
from .encoder_record import EncoderRecord
from .errors import CacheError, HodorError, InterruptedCacheError
from .files import atomic_path, replace_dir, write_json_atomic, write_text_atomic
from .cache_layout import (
    SCHEMA_VERSION,
    CacheSpec,
    CameraSpec,
    FrameData,
    camera_array_shapes,
    create_cache,
    episode_rows,
    is_cache,
    open_cache,
    spec_from_cache,
    to_jsonable,
)
from .packing import pack_cache
from .slots import SLOT_ARRAYS, SlotArray, array_path, field_path
from .storage import Location, locate
from .tree import SlotTree, read_tree, write_tree

__all__ = [
    "SCHEMA_VERSION", "SLOT_ARRAYS", "CacheError", "HodorError", "InterruptedCacheError", "CacheSpec", "CameraSpec", "EncoderRecord",
    "FrameData", "Location", "SlotArray", "SlotTree",
    "array_path", "atomic_path", "camera_array_shapes", "create_cache", "episode_rows", "field_path", "is_cache", "locate", "open_cache", "pack_cache",
    "read_tree", "replace_dir", "resolve_device", "spec_from_cache", "to_jsonable", "write_json_atomic", "write_text_atomic",
    "write_tree",
]
