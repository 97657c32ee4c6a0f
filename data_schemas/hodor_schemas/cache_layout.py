"""The Zarr v3 layout of a HODOR slot-tree cache: the contract between `hodor_pre` and `hodor_train`.

```
attrs   schema_version, cameras, entities, max_parts, mask_size, dataset{...}, models{...}, config{...},
        preset, for_results, episode_tasks, feature_dims{camera: {scene, slot, image_size, input_size, dense_grid}},
        layout_complete
episodes/index (E,) int64    dataset episode index of each cached episode, in dataset order
episodes/start (E,) int64    first row of the episode in frames/*
episodes/length (E,) int64
episodes/done (E,) bool      completion mark, written after all of the episode's slots
frames/episode_index (T,) int64   frames/frame_index (T,) int64   frames/timestamp (T,) float32
frames/action (T,A) float32       frames/state (T,S) float32  (S = 0 when the dataset has no state)
frames/privileged (T,E) float32   a simulator's privileged state (E = 0 without it; absent in older caches)
stats/{action,state,privileged}/{mean,std,min,max} (A,) / (S,) / (E,) float32
cameras/<key>/scene/feature (T,Ds) float16    scene/box (T,4) float32
cameras/<key>/objects/feature (T,K,D) float16 objects/box (T,K,4) float32  objects/valid (T,K) bool
cameras/<key>/objects/mask (T,K,h,w) bool
cameras/<key>/parts/feature (T,P,D) float16   parts/box (T,P,4) float32  parts/valid (T,P) bool
cameras/<key>/parts/parent (T,P) int16 (-1 where invalid)   parts/mask (T,P,h,w) bool
cameras/<key>/dense/feature (T,gh,gw,D) float16   (only with --store-dense)
```
T is every frame of the cached episodes in dataset order, K the number of entities, P = K x M part slots.
The per-camera arrays are defined once, in the slot table of slots.py (SLOT_ARRAYS); this list shows them.
Boxes are x0, y0, x1, y1 normalised to [0, 1]. Masks are stored at `mask_size` (h, w), nearest-neighbour
resized from the camera's frames, for drawing only: features were pooled at full resolution.

Per-camera arrays are created chunked one frame along T so that chunks never straddle two episodes: writing
an episode never rewrites a chunk of another, which is what makes an interrupted precompute resumable with a
result identical to an uninterrupted one. Once every episode is done they are packed into chunks of many
frames for fast reading (packing.py; `attrs["packed"]`). Frame-level arrays (actions, state, indices,
statistics) come from the dataset alone and are written once, when the cache is created.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from .errors import CacheError, HodorError, InterruptedCacheError
from .integrity import WRITE_EVERY_CHUNK, chunk_damage, damaged_cache
from .slots import SLOT_ARRAYS, SlotArray, array_path
from .storage import Location, locate

SCHEMA_VERSION = 1


@dataclass(frozen=True)
class CameraSpec:
    """What one camera's slot trees look like in the cache."""

    key: str
    """Dataset feature key, for example `observation.images.top`."""
    scene_dim: int
    """Ds: width of the scene feature (the backbone's global token)."""
    slot_dim: int
    """D: width of object and part features (pooled patch features)."""
    image_size: tuple[int, int]
    """(H, W) of the camera's frames."""
    input_size: tuple[int, int] | None = None
    """(h, w) the backbone saw the camera's frames at; None in caches written before it was recorded, whose
    config's input_size is that (h, w)."""
    dense_grid: tuple[int, int] | None = None
    """(gh, gw) of the stored patch grid, or None when dense features are not stored."""


@dataclass(frozen=True)
class CacheSpec:
    """Everything that fixes the shapes of a cache."""

    episodes: tuple[int, ...]
    """Dataset episode indices, in dataset order."""
    lengths: tuple[int, ...]
    """Frames per episode, aligned with `episodes`."""
    entities: tuple[str, ...]
    """Object names in slot order (K of them)."""
    max_parts: int
    """M: part slots per object; P = K x M."""
    cameras: tuple[CameraSpec, ...]
    action_dim: int
    state_dim: int
    """0 when the dataset has no `observation.state`."""
    privileged_dim: int = 0
    """E: width of the privileged state (a simulator recording's furniture offset, hodor_pre.simulators.PRIVILEGED_KEY);
    0 when the dataset has none. Only the oracle reads it."""
    mask_size: tuple[int, int] = (112, 112)
    """(h, w) at which object and part masks are stored for drawing."""

    def __post_init__(self) -> None:
        if len(self.episodes) != len(self.lengths):
            raise ValueError("episodes and lengths must be of equal length")
        if self.max_parts < 0 or self.state_dim < 0 or self.privileged_dim < 0:  # PartRules checks --max-parts; a shape is never negative
            raise ValueError(f"max_parts and state_dim must be >= 0, got {self.max_parts} and {self.state_dim}")
        # The rest follows from the dataset and the options a user chose.
        if not self.episodes:
            raise HodorError("a cache needs at least one episode: select one or more of the dataset's episodes with `episodes`")
        empty = [ep for ep, n in zip(self.episodes, self.lengths) if n < 1]
        if empty:
            raise HodorError(f"episode {empty[0]} has no frames: leave it out with `episodes`")
        if not self.cameras:
            raise HodorError("a cache needs at least one camera: pass `cameras` with one of the dataset's observation.images.* keys")
        if min(self.mask_size) < 1:
            raise HodorError(f"`mask_size` {self.mask_size[0]} must be at least 1 (pixels of the stored masks)")
        if self.action_dim < 1:
            raise HodorError("the dataset's `action` feature has no dimensions: a behaviour-cloning cache needs actions")

    @classmethod
    def from_dict(cls, s: dict[str, Any]) -> "CacheSpec":
        """A CacheSpec from its JSON form (`to_jsonable`); fields added since it was written take their defaults."""
        cameras = tuple(
            CameraSpec(**{**c, "image_size": tuple(c["image_size"]), "input_size": tuple(c["input_size"]) if c.get("input_size") else None,
                          "dense_grid": tuple(c["dense_grid"]) if c.get("dense_grid") else None})
            for c in s["cameras"]
        )
        return cls(**{**s, "episodes": tuple(s["episodes"]), "lengths": tuple(s["lengths"]), "entities": tuple(s["entities"]),
                      "cameras": cameras, "mask_size": tuple(s["mask_size"])})

    @property
    def num_frames(self) -> int:
        return int(sum(self.lengths))

    @property
    def num_objects(self) -> int:
        return len(self.entities)

    @property
    def num_parts(self) -> int:
        return len(self.entities) * self.max_parts

    def layout_attrs(self) -> dict[str, Any]:
        """The root attributes that describe the per-camera arrays (also fields of the encoder record)."""
        return {
            "schema_version": SCHEMA_VERSION,
            "cameras": [c.key for c in self.cameras],
            "entities": list(self.entities),
            "max_parts": self.max_parts,
            "mask_size": list(self.mask_size),
            "feature_dims": {
                c.key: {
                    "scene": c.scene_dim, "slot": c.slot_dim, "image_size": list(c.image_size),
                    "input_size": list(c.input_size) if c.input_size else None,
                    "dense_grid": list(c.dense_grid) if c.dense_grid else None,
                }
                for c in self.cameras
            },
        }


@dataclass
class FrameData:
    """Frame-level arrays read from the dataset, T rows in dataset order."""

    episode_index: np.ndarray  # (T,) int64
    frame_index: np.ndarray  # (T,) int64
    timestamp: np.ndarray  # (T,) float32
    action: np.ndarray  # (T, A) float32
    state: np.ndarray  # (T, S) float32
    privileged: np.ndarray  # (T, E) float32


def _frame_chunk(shape: tuple[int, ...]) -> tuple[int, ...]:
    # Frame-level arrays are written once; chunks of up to 4096 rows keep them few and fast to read.
    # Chunk sizes must be positive, also for an empty trailing dimension (state (T, 0) without state).
    return (min(shape[0], 4096), *(max(1, n) for n in shape[1:]))


def _per_frame_chunk(shape: tuple[int, ...]) -> tuple[int, ...]:
    return (1, *shape[1:])


def slot_dims(spec: CacheSpec, cam: CameraSpec) -> dict[str, int]:
    """The size of every dimension name of the slot table (slots.py) for one camera of a cache."""
    h, w = spec.mask_size
    dims = {"T": spec.num_frames, "K": spec.num_objects, "P": spec.num_parts, "Ds": cam.scene_dim, "D": cam.slot_dim, "h": h, "w": w}
    if cam.dense_grid is not None:
        dims["gh"], dims["gw"] = cam.dense_grid
    return dims


def camera_arrays(spec: CacheSpec, cam: CameraSpec) -> list[tuple[SlotArray, tuple[int, ...]]]:
    """The arrays one camera's group holds (dense only when the camera stores a patch grid), with their shapes."""
    dims = slot_dims(spec, cam)
    return [(a, a.shape_for(dims)) for a in SLOT_ARRAYS if not a.optional or cam.dense_grid is not None]


def camera_array_shapes(spec: CacheSpec, cam: CameraSpec) -> dict[tuple[str, str], tuple[tuple[int, ...], Any]]:
    """Shape and dtype of every per-camera array, keyed by (level, name)."""
    return {(a.level, a.name): (shape, a.dtype) for a, shape in camera_arrays(spec, cam)}


def frame_stats(x: np.ndarray) -> dict[str, np.ndarray]:
    """Per-dimension mean, std (population), min and max of frames (T, D), as the cache's stats/ store them."""
    x = x.astype(np.float64)
    if x.shape[1] == 0:
        empty = np.zeros((0,), np.float32)
        return {"mean": empty, "std": empty, "min": empty, "max": empty}
    return {
        "mean": x.mean(0).astype(np.float32),
        "std": x.std(0).astype(np.float32),
        "min": x.min(0).astype(np.float32),
        "max": x.max(0).astype(np.float32),
    }


def create_cache(path: str | Path | Location, spec: CacheSpec, frames: FrameData, attrs: dict[str, Any]) -> zarr.Group:
    """Create a cache (at a local path or an fsspec URL, see storage.py) with every array preallocated and the
    frame-level arrays filled.

    Per-camera arrays start as invalid slots (their fill in slots.SLOT_ARRAYS: zero features, valid False,
    parent -1); `episodes/done` is
    False everywhere. `attrs["layout_complete"]` is set last, so a cache whose creation was interrupted is
    recognisable and can be created again.
    """
    T = spec.num_frames
    for name in ("episode_index", "frame_index", "timestamp", "action", "state", "privileged"):
        if len(getattr(frames, name)) != T:
            raise HodorError(
                f"the dataset's frame table has {len(getattr(frames, name))} rows of {name} but its episode metadata "
                f"counts {T} frames: the dataset is inconsistent; re-record or re-convert it"
            )
    root = zarr.open_group(locate(path).store(), mode="w", zarr_format=3)
    # The attributes first, so that even a cache whose creation was interrupted says it is one (`is_cache`).
    # every_chunk: each chunk is stored, fill-valued or not, so that a missing one is damage (integrity.py).
    root.attrs.update({**attrs, **spec.layout_attrs(), "every_chunk": True})

    def put(name: str, data: np.ndarray, chunks: tuple[int, ...] | None = None) -> None:
        arr = root.create_array(name, shape=data.shape, dtype=data.dtype, chunks=chunks or _frame_chunk(data.shape),
                                config=WRITE_EVERY_CHUNK)
        arr[...] = data

    starts = np.concatenate([[0], np.cumsum(spec.lengths)[:-1]]).astype(np.int64)
    put("episodes/index", np.asarray(spec.episodes, np.int64))
    put("episodes/start", starts)
    put("episodes/length", np.asarray(spec.lengths, np.int64))
    # One chunk per episode so marking one episode done never rewrites another's mark.
    put("episodes/done", np.zeros(len(spec.episodes), np.bool_), chunks=(1,))

    put("frames/episode_index", frames.episode_index.astype(np.int64))
    put("frames/frame_index", frames.frame_index.astype(np.int64))
    put("frames/timestamp", frames.timestamp.astype(np.float32))
    put("frames/action", frames.action.astype(np.float32))
    put("frames/state", frames.state.astype(np.float32).reshape(T, spec.state_dim))
    put("frames/privileged", frames.privileged.astype(np.float32).reshape(T, spec.privileged_dim))
    for key, data in (("action", frames.action), ("state", frames.state.reshape(T, spec.state_dim)),
                      ("privileged", frames.privileged.reshape(T, spec.privileged_dim))):
        for stat, value in frame_stats(data).items():
            put(f"stats/{key}/{stat}", value, chunks=(max(1, value.shape[0]),))

    for cam in spec.cameras:
        for a, shape in camera_arrays(spec, cam):
            root.create_array(
                array_path(cam.key, a.level, a.name), shape=shape, dtype=a.dtype,
                chunks=_per_frame_chunk(shape), fill_value=a.fill_value,
            )

    root.attrs["layout_complete"] = True
    return root


def is_cache(path: str | Path | Location) -> bool:
    """Whether `path` holds a hodor cache of any schema version, finished or not, or nothing at all (an empty
    folder): what `hodor precompute --overwrite` may replace. Anything else is someone's files."""
    location = locate(path)
    if not location.exists() or (location.fs.isdir(location.path) and not location.fs.ls(location.path)):
        return True
    try:
        return "schema_version" in zarr.open_group(location.store(read_only=True), mode="r").attrs
    except Exception:  # zarr raises several types for what is not a group
        return False


def open_cache(path: str | Path | Location, mode: str = "r", require_complete: bool = True) -> zarr.Group:
    """Open a cache (at a local path or an fsspec URL, see storage.py) and check that this code can read it.

    Raises CacheError with a one-line message naming the problem and the fix; InterruptedCacheError (a
    CacheError) for a cache whose creation was interrupted, which can be created again from scratch.
    """
    path = locate(path)
    if not path.exists():
        raise CacheError(f"cache {path} does not exist: make one with `hodor precompute --dataset D --out {path}`")
    try:
        root = zarr.open_group(path.store(read_only=mode == "r"), mode=mode)
    except Exception as exc:  # zarr raises several types for a folder that is not a group
        raise CacheError(f"{path} is not a Zarr cache ({type(exc).__name__}): point `cache` at a hodor precompute output") from None
    version = root.attrs.get("schema_version")
    if version is None:
        raise CacheError(f"{path} has no schema_version: it was not written by hodor precompute")
    if version != SCHEMA_VERSION:
        raise CacheError(
            f"{path} has cache schema version {version!r}; this hodor reads version {SCHEMA_VERSION}: "
            "re-run hodor precompute to rebuild it"
        )
    if not root.attrs.get("layout_complete", False):
        raise InterruptedCacheError(f"{path} was interrupted while being created: re-run the same hodor precompute command")
    if require_complete:
        done = root["episodes/done"][:]
        if not done.all():
            raise CacheError(
                f"{path} is incomplete ({int(done.sum())} of {done.size} episodes done): "
                "re-run the same hodor precompute command to finish it"
            )
        if root.attrs.get("packed") is False:  # precompute's caches say so until packed; others (synthetic) never
            raise CacheError(f"{path} is still being written (its episodes are encoded, their packing is not finished): "
                             "wait for hodor precompute to end, or re-run the same command to finish it")
        damage = chunk_damage(root) if root.attrs.get("every_chunk") else []
        if damage:
            raise damaged_cache(path, root, damage[:1])
    return root


def episode_rows(root: zarr.Group, position: int) -> slice:
    """Rows of frames/* and cameras/* that belong to the episode at `position` in episodes/index."""
    start = int(root["episodes/start"][position])
    return slice(start, start + int(root["episodes/length"][position]))


def spec_from_cache(root: zarr.Group) -> CacheSpec:
    """Rebuild the CacheSpec a cache was created with."""
    dims = root.attrs["feature_dims"]
    cameras = tuple(
        CameraSpec(
            key=key, scene_dim=d["scene"], slot_dim=d["slot"], image_size=tuple(d["image_size"]),
            input_size=tuple(d["input_size"]) if d.get("input_size") else None,
            dense_grid=tuple(d["dense_grid"]) if d.get("dense_grid") else None,
        )
        for key, d in dims.items()
    )
    return CacheSpec(
        episodes=tuple(int(e) for e in root["episodes/index"][:]),
        lengths=tuple(int(n) for n in root["episodes/length"][:]),
        entities=tuple(root.attrs["entities"]),
        max_parts=int(root.attrs["max_parts"]),
        cameras=cameras,
        action_dim=int(root["frames/action"].shape[1]),
        state_dim=int(root["frames/state"].shape[1]),
        privileged_dim=int(root["frames/privileged"].shape[1]) if "frames/privileged" in root else 0,
        mask_size=tuple(root.attrs["mask_size"]),
    )


def to_jsonable(obj: Any) -> Any:
    """Turn dataclasses, tuples, paths and numpy scalars into JSON types for Zarr attributes."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj
