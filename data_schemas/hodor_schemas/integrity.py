"""Whether a cache holds every chunk its layout says it has, and whether each can be read.

Zarr reads a chunk that is not in the store as the array's fill value, so a deleted chunk file reads back as
zero features while `valid` says the slot is there, and training would learn from it. Caches are therefore
written with every chunk stored, even one equal to the fill value (`every_chunk`; `attrs["every_chunk"]`), so
that a missing chunk is damage, found by a listing of the store that reads no chunk (`chunk_damage`): when
precompute marks an episode done, and when a cache is opened to be read whole (layout.open_cache). With
`read=True` every chunk is also read and decoded (`hodor inspect-cache --verify`, and a precompute rerun of a
finished cache, which re-encodes the episodes whose rows a damaged chunk holds). Caches written before
`every_chunk` may lack chunks that were all fill and cannot be checked this way.
"""

from __future__ import annotations

import asyncio
import itertools
import math
from dataclasses import dataclass

import numpy as np
import zarr
from zarr.core.sync import sync as zarr_sync

from .errors import CacheError, describe

WRITE_EVERY_CHUNK = {"write_empty_chunks": True}
"""The zarr array config under which a chunk equal to the fill value is stored, not left out."""
PER_FRAME = ("frames/", "cameras/")
"""Arrays whose first axis is the cache's frames (T), in episode order."""
PACKING = ".packing"
"""Suffix of the copy that packing writes beside an array (packing.py): not part of the cache's layout, and left for
the next packing to finish or remove where one was killed, so it is never checked for damage."""


def every_chunk(array: zarr.Array) -> zarr.Array:
    """`array` writing every chunk it is given, fill-valued ones included."""
    return array.with_config(WRITE_EVERY_CHUNK)


@dataclass(frozen=True)
class Damage:
    """Damaged chunks of one array."""

    array: str
    """Its path in the cache, such as cameras/observation.images.top/objects/feature."""
    what: str
    """`missing chunks`, or `an unreadable chunk (...)`."""
    episodes: tuple[int, ...]
    """Positions in episodes/index of the episodes whose rows the chunks hold; () for an array not per frame."""
    chunks: tuple[tuple[int, ...], ...]
    """The damaged chunks' grid coordinates."""

    def describe(self, root: zarr.Group) -> str:
        if not self.episodes:
            return f"{self.array} has {self.what}"
        index = root["episodes/index"][:]
        names = ", ".join(str(int(index[p])) for p in self.episodes[:5]) + (", ..." if len(self.episodes) > 5 else "")
        return f"{self.array} has {self.what} (episode {names})"


def _arrays(root: zarr.Group) -> list[tuple[str, zarr.Array]]:
    return sorted((name, a) for name, a in root.members(max_depth=None)
                  if isinstance(a, zarr.Array) and not name.endswith(PACKING))


def _stored_keys(root: zarr.Group, names: list[str]) -> dict[str, set[str]]:
    """Array name -> the chunk keys the store holds for it: every array's listing at once, so that on object storage
    the round trips overlap (one listing per array, each a LIST request per 1000 keys)."""
    async def collect(name: str) -> set[str]:
        return {key async for key in root.store.list_prefix(f"{name}/c/")}

    async def collect_all() -> list[set[str]]:
        return await asyncio.gather(*(collect(name) for name in names))

    return dict(zip(names, zarr_sync(collect_all())))


def chunk_damage(root: zarr.Group, positions: list[int] | None = None, read: bool = False) -> list[Damage]:
    """The damaged chunks of a cache written with every chunk stored, per array: chunks missing from the store
    and, with `read`, chunks that cannot be read. `positions`: check only the per-frame rows of these episodes
    (positions in episodes/index) and skip the arrays not per frame; None: the whole cache."""
    starts, lengths = root["episodes/start"][:], root["episodes/length"][:]
    rows = None if positions is None else np.concatenate([np.arange(starts[p], starts[p] + lengths[p]) for p in positions] or [np.zeros(0, int)])
    arrays = [(name, array) for name, array in _arrays(root) if positions is None or name.startswith(PER_FRAME)]
    listed = _stored_keys(root, [name for name, _ in arrays])
    damage = []
    for name, array in arrays:
        per_frame = name.startswith(PER_FRAME)
        grid = [range(math.ceil(s / c)) for s, c in zip(array.shape, array.chunks)]
        if positions is not None:
            grid[0] = sorted(set((rows // array.chunks[0]).tolist()))
        encode = array.metadata.chunk_key_encoding.encode_chunk_key
        missing = [c for c in itertools.product(*grid) if f"{name}/{encode(c)}" not in listed[name]]
        bad, what = missing, "missing chunks"
        if not missing and read:
            bad, what = _unreadable(array, grid)
        if bad:
            damage.append(Damage(name, what, _episodes_of(bad, array.chunks[0], starts, lengths) if per_frame else (), tuple(bad)))
    return damage


def _unreadable(array: zarr.Array, grid: list) -> tuple[list[tuple[int, ...]], str]:
    """The first chunk of `array` that cannot be read, and why (none: [], "")."""
    for coords in itertools.product(*grid):
        try:
            array.get_block_selection(coords)
        except Exception as exc:  # a truncated or corrupted chunk: the codec's own error
            return [coords], f"an unreadable chunk ({describe(exc, 80)})"
    return [], ""


def _episodes_of(chunks: list[tuple[int, ...]], frames_per_chunk: int, starts: np.ndarray, lengths: np.ndarray) -> tuple[int, ...]:
    """Positions of the episodes with a row in any of `chunks` (by their first coordinate)."""
    found = set()
    for first in {c[0] for c in chunks}:
        lo, hi = first * frames_per_chunk, (first + 1) * frames_per_chunk  # rows [lo, hi)
        found.update(np.nonzero((starts < hi) & (starts + lengths > lo))[0].tolist())
    return tuple(sorted(found))


def cache_damage(root: zarr.Group, read: bool = False) -> list[Damage]:
    """`chunk_damage` of what a cache has written so far: all of a finished (packed) cache, else the rows of its
    episodes marked done; none for a cache written before every chunk was stored, which cannot be checked."""
    if not root.attrs.get("every_chunk"):
        return []
    finished = bool(root.attrs.get("packed", True))
    return chunk_damage(root, None if finished else np.nonzero(root["episodes/done"][:])[0].tolist(), read=read)


def drop_chunks(root: zarr.Group, damage: Damage) -> None:
    """Remove the damaged chunks from the store, so that what is written into them next starts from the fill value
    instead of failing on (or keeping) their unreadable bytes."""
    encode = root[damage.array].metadata.chunk_key_encoding.encode_chunk_key
    for coords in damage.chunks:
        zarr_sync(root.store.delete(f"{damage.array}/{encode(coords)}"))


def damaged_cache(path: object, root: zarr.Group, damage: list[Damage]) -> CacheError:
    """The one-line refusal of a cache with `damage`, and its fix."""
    return CacheError(f"{path} is damaged: {'; '.join(d.describe(root) for d in damage)}: re-run the same hodor precompute "
                      "command to re-encode what it lost")
