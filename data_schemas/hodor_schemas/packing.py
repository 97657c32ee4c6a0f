"""Packing a finished cache: per-camera arrays rewritten from one-frame chunks into chunks of many frames.

While episodes are encoded, per-camera arrays are chunked one frame along T, so that writing an episode
never touches a chunk of another and an interrupted precompute resumes exactly. Reading one-frame chunks
costs zarr about 0.3 ms of Python per chunk and array, which makes loading and streaming a large cache slow.
Once every episode is done, each array is therefore copied into a sibling array `<name>.packing` chunked about
1 MiB along T, which then takes the original's place. The values do not change.

The swap is made of fsspec operations that local disk and object stores both have (exists, find, rm, mv), so
one code path packs either (storage.py). A move is a rename on local disk but, on an object store, a copy of
every object followed by the deletion of the source. Crash safety therefore rests on one rule: the original is
removed only once its copy is complete and whole. A copy is complete when its `complete` attribute is set,
and that attribute holds the number of objects the copy was written with, so the copy is whole while that many
are still there. Killed at any moment, packing is finished by running it again, from what it finds:
- a whole copy: the original (intact, partly removed, or partly overwritten by an interrupted move) is removed
  and the copy moved into its place;
- any other copy: it is incomplete, and the original is intact, or it lost objects to the deletion that ends
  a move, and the move had copied all of it already; either way it is removed, and the array in place is
  packed unless it already is.
`attrs["packed"]` is set last.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import zarr

from .integrity import PACKING, WRITE_EVERY_CHUNK
from .slots import SLOT_ARRAYS, camera_group
from .storage import Location, locate

TARGET_CHUNK_BYTES = 1 << 20
COPY_FRAMES = 4096
"""Frames copied per read-write step (bounds memory for large caches)."""


def frames_per_chunk(frame_bytes: int) -> int:
    """A power of two of frames whose chunk is about TARGET_CHUNK_BYTES (between 1 and 4096 frames)."""
    n = max(1, TARGET_CHUNK_BYTES // max(1, frame_bytes))
    return min(4096, 1 << (n.bit_length() - 1))


def _is_whole_copy(copy: Location) -> bool:
    """Whether `copy` was completed and has lost none of its objects since."""
    try:
        complete = zarr.open_array(copy.store(read_only=True), mode="r").attrs.get("complete")
    except Exception:  # its zarr.json is missing or was deleted first by an interrupted move: not whole
        return False
    return isinstance(complete, int) and len(copy.fs.find(copy.path)) == complete


def _replace(array: Location, copy: Location) -> None:
    """Put the whole `copy` in the place of `array`; rerun after a crash, it picks up where it stopped."""
    array.remove()
    array.fs.mv(copy.path, array.path, recursive=True)


def _pack_array(array: Location) -> None:
    copy = array.suffixed(PACKING)
    if copy.fs.exists(copy.path):
        if _is_whole_copy(copy):
            _replace(array, copy)
            return
        copy.remove()
    source = zarr.open_array(array.store(read_only=True), mode="r")
    if source.chunks[0] > 1 or source.shape[0] <= 1:
        return  # already packed (or nothing to pack)
    frame_bytes = int(np.prod(source.shape[1:], dtype=np.int64)) * source.dtype.itemsize
    chunks = (min(source.shape[0], frames_per_chunk(frame_bytes)), *source.chunks[1:])
    target = zarr.create_array(
        copy.store(), shape=source.shape, dtype=source.dtype, chunks=chunks, fill_value=source.fill_value,
        compressors=source.compressors, zarr_format=3, config=WRITE_EVERY_CHUNK,
    )
    step = max(chunks[0], COPY_FRAMES // chunks[0] * chunks[0])
    for start in range(0, source.shape[0], step):
        target[start : start + step] = source[start : start + step]
    # Rewriting zarr.json with the attribute keeps the number of objects: the count includes it.
    target.attrs["complete"] = len(copy.fs.find(copy.path))
    _replace(array, copy)


def pack_cache(path: str | Path | Location) -> None:
    """Rechunk every per-camera array of a finished cache, local or on an object store, for fast reading
    (idempotent, resumable)."""
    cache = locate(path)
    root = zarr.open_group(cache.store(), mode="r+")
    if root.attrs.get("packed"):
        return
    for camera in root.attrs["cameras"]:
        base = cache.join(camera_group(camera))
        for a in SLOT_ARRAYS:
            if not a.optional or cache.fs.exists(base.join(a.level).path):
                _pack_array(base.join(a.path))
    root.attrs["packed"] = True
