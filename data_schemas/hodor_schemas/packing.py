"""Packing a finished cache: per-camera arrays rewritten from one-frame chunks into chunks of many frames.

While episodes are encoded, per-camera arrays are chunked one frame along T, so that writing an episode
never touches a chunk of another and an interrupted precompute resumes exactly. Reading one-frame chunks
costs zarr about 0.3 ms of Python per chunk and array, which makes loading and streaming a large cache slow.
Once every episode is done, each array is therefore copied into a new array chunked about 1 MiB along T, and
the new array takes the old one's place by two renames. The values do not change.

Killed at any moment, packing is finished by running it again: an array whose copy is complete replaces the
original, an incomplete copy is discarded, and the original is never removed before its replacement is in
place. `attrs["packed"]` is set last.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import zarr

from .slots import SLOT_ARRAYS, camera_group

TARGET_CHUNK_BYTES = 1 << 20
COPY_FRAMES = 4096
"""Frames copied per read-write step (bounds memory for large caches)."""
PACKING, UNPACKED = ".packing", ".unpacked"


def frames_per_chunk(frame_bytes: int) -> int:
    """A power of two of frames whose chunk is about TARGET_CHUNK_BYTES (between 1 and 4096 frames)."""
    n = max(1, TARGET_CHUNK_BYTES // max(1, frame_bytes))
    return min(4096, 1 << (n.bit_length() - 1))


def _pack_array(array_dir: Path) -> None:
    tmp = array_dir.with_name(array_dir.name + PACKING)
    old = array_dir.with_name(array_dir.name + UNPACKED)
    # Finish or undo an interrupted swap.
    if old.exists():
        if array_dir.exists():
            shutil.rmtree(old)
            return
        if tmp.exists() and zarr.open_array(str(tmp), mode="r").attrs.get("complete"):
            tmp.rename(array_dir)
            shutil.rmtree(old)
            return
        old.rename(array_dir)
    if tmp.exists():
        shutil.rmtree(tmp)
    source = zarr.open_array(str(array_dir), mode="r")
    if source.chunks[0] > 1 or source.shape[0] <= 1:
        return  # already packed (or nothing to pack)
    frame_bytes = int(np.prod(source.shape[1:], dtype=np.int64)) * source.dtype.itemsize
    chunks = (min(source.shape[0], frames_per_chunk(frame_bytes)), *source.chunks[1:])
    target = zarr.create_array(
        str(tmp), shape=source.shape, dtype=source.dtype, chunks=chunks, fill_value=source.fill_value,
        compressors=source.compressors, zarr_format=3,
    )
    step = max(chunks[0], COPY_FRAMES // chunks[0] * chunks[0])
    for start in range(0, source.shape[0], step):
        target[start : start + step] = source[start : start + step]
    target.attrs["complete"] = True
    array_dir.rename(old)
    tmp.rename(array_dir)
    shutil.rmtree(old)


def pack_cache(path: str | Path) -> None:
    """Rechunk every per-camera array of a finished cache for fast reading (idempotent, resumable)."""
    path = Path(path)
    root = zarr.open_group(str(path), mode="r+")
    if root.attrs.get("packed"):
        return
    for camera in root.attrs["cameras"]:
        base = path / camera_group(camera)
        for a in SLOT_ARRAYS:
            if not a.optional or (base / a.level).exists():
                _pack_array(base / a.path)
    root.attrs["packed"] = True
