"""Synthetic slot-tree caches for tests and benchmarks: the real layout, made-up content.

`make_synthetic_cache` writes a complete cache through `create_cache` and `write_tree`, as precompute does,
with several cameras, episodes of unequal length, state, some invalid objects and parts, and actions that are
a chosen function of the slots (by default of one object's box), so that whether a policy learns can be
measured: a policy that reads that box can fit the actions, one that only sees the scene feature cannot
(unless `scene_carries_box`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from hodor_schemas.cache_layout import CacheSpec, CameraSpec, FrameData, create_cache, episode_rows
from hodor_schemas.tree import SlotTree, write_tree

ActionFn = Callable[[dict[str, SlotTree], np.ndarray], np.ndarray]
"""(trees of one episode per camera, each with a leading T; state (T, S)) -> actions (T, A)."""


def object_box_action(trees: dict[str, SlotTree], state: np.ndarray, action_dim: int = 7) -> np.ndarray:
    """A fixed smooth function of the first camera's object-0 box: (T, 4) -> (T, action_dim)."""
    box = next(iter(trees.values())).object_box[:, 0]  # (T, 4)
    weights = np.random.default_rng(1234).normal(size=(4, action_dim))
    return np.tanh(3.0 * (box - 0.5) @ weights).astype(np.float32)


def make_synthetic_cache(
    path: str | Path,
    *,
    lengths: tuple[int, ...] = (40, 31, 52, 27, 45, 36, 48, 33, 42, 29),
    cameras: tuple[str, ...] = ("observation.images.top", "observation.images.wrist"),
    entities: tuple[str, ...] = ("eggplant", "pot", "spoon"),
    max_parts: int = 3,
    scene_dim: int = 32,
    slot_dim: int = 24,
    action_dim: int = 7,
    state_dim: int = 7,
    privileged_dim: int = 0,
    dense_grid: tuple[int, int] | None = None,
    scene_carries_box: bool = False,
    action_fn: ActionFn | None = None,
    invalid_rate: float = 0.25,
    mask_size: tuple[int, int] = (8, 8),
    preset: str = "synthetic",
    for_results: bool = False,
    seed: int = 0,
) -> Path:
    """Write a complete synthetic cache at `path` and return the path.

    Object 0 is valid on every frame and its box follows a smooth per-episode trajectory (seen by each
    camera through a fixed affine map); the other objects are invalid on about `invalid_rate` of the frames;
    each valid object has 0 to `max_parts` valid parts inside its box. Features are per-entity identity
    vectors plus noise, so they carry no box. State is an independent random walk; the privileged state (`privileged_dim` wide) a per-episode constant, as a
    simulator's furniture offset is. Actions are
    `action_fn(trees, state)`, by default `object_box_action`.
    """
    rng = np.random.default_rng(seed)
    K, M = len(entities), max_parts
    spec = CacheSpec(
        episodes=tuple(range(len(lengths))), lengths=tuple(lengths), entities=tuple(entities), max_parts=M,
        cameras=tuple(
            CameraSpec(key=key, scene_dim=scene_dim, slot_dim=slot_dim, image_size=(96, 96), dense_grid=dense_grid)
            for key in cameras
        ),
        action_dim=action_dim, state_dim=state_dim, privileged_dim=privileged_dim, mask_size=mask_size,
    )
    object_identity = rng.normal(size=(K, slot_dim))
    part_identity = rng.normal(size=(K, M, slot_dim))
    camera_maps = [(rng.uniform(0.6, 1.0), rng.uniform(-0.1, 0.1, size=2)) for _ in cameras]

    episodes = []
    for length in lengths:
        t = np.arange(length)[:, None]
        center = np.clip(rng.uniform(0.3, 0.7, 2) + rng.uniform(0.1, 0.25, 2) * np.sin(rng.uniform(0.05, 0.2, 2) * t + rng.uniform(0, 6.3, 2)), 0.15, 0.85)
        trees = {key: _camera_tree(rng, center, scale, shift, object_identity, part_identity, spec, cam, invalid_rate, scene_carries_box)
                 for key, cam, (scale, shift) in zip(cameras, spec.cameras, camera_maps)}
        state = np.cumsum(rng.normal(scale=0.1, size=(length, state_dim)), axis=0).astype(np.float32)
        action = (action_fn or (lambda tr, st: object_box_action(tr, st, action_dim)))(trees, state)
        episodes.append((trees, state, np.asarray(action, np.float32).reshape(length, action_dim)))

    frames = FrameData(
        episode_index=np.concatenate([np.full(n, e) for e, n in zip(spec.episodes, lengths)]),
        frame_index=np.concatenate([np.arange(n) for n in lengths]),
        timestamp=np.concatenate([np.arange(n) / 10.0 for n in lengths]).astype(np.float32),
        action=np.concatenate([a for _, _, a in episodes]),
        state=np.concatenate([s for _, s, _ in episodes]),
        privileged=np.concatenate([np.repeat(rng.uniform(-0.1, 0.1, (1, privileged_dim)), n, 0) for n in lengths]).astype(np.float32),
    )
    attrs = {
        "config": {"synthetic": {"seed": seed, "scene_carries_box": scene_carries_box, "invalid_rate": invalid_rate}},
        "models": {"backbone": {"id": "synthetic", "revision": None, "sha256": None}},
        "preset": preset,
        "for_results": for_results,
        "dataset": {"repo_id": "synthetic/boxes", "root": None, "fps": 10},
        "episode_tasks": ["put the eggplant in the pot"] * len(lengths),
    }
    root = create_cache(path, spec, frames, attrs)
    for position, (trees, _, _) in enumerate(episodes):
        for key, tree in trees.items():
            write_tree(root, key, episode_rows(root, position), tree)
        root["episodes/done"][position] = True
    return Path(path)


def _camera_tree(rng, center, scale, shift, object_identity, part_identity, spec, cam, invalid_rate, scene_carries_box) -> SlotTree:
    T, K, M, D = len(center), spec.num_objects, spec.max_parts, cam.slot_dim
    half = rng.uniform(0.05, 0.15, size=(K, 2))
    centers = np.stack([np.clip(center * scale + shift, 0.1, 0.9)]
                       + [np.broadcast_to(rng.uniform(0.2, 0.8, 2), (T, 2)) for _ in range(K - 1)], axis=1)  # (T, K, 2)
    object_box = np.concatenate([centers - half, centers + half], -1).clip(0, 1).astype(np.float32)  # (T, K, 4)
    object_valid = rng.random((T, K)) >= invalid_rate
    object_valid[:, 0] = True
    object_feature = object_identity[None] + 0.1 * rng.normal(size=(T, K, D))

    n_parts = np.where(object_valid, rng.integers(0, M + 1, size=(T, K)), 0)  # valid parts per object
    part_valid = (np.arange(M)[None, None] < n_parts[..., None]).reshape(T, K * M)
    part_parent = np.where(part_valid, np.repeat(np.arange(K), M)[None], -1)
    lo, hi = np.repeat(object_box[..., :2], M, 1), np.repeat(object_box[..., 2:], M, 1)  # (T, P, 2)
    a, b = rng.uniform(size=(2, T, K * M, 2))
    part_box = np.concatenate([lo + (hi - lo) * np.minimum(a, b), lo + (hi - lo) * np.maximum(a, b)], -1)
    part_feature = part_identity.reshape(1, K * M, D) + 0.1 * rng.normal(size=(T, K * M, D))

    scene_feature = rng.normal(size=(T, cam.scene_dim))
    if scene_carries_box:
        scene_feature[:, :4] = 4.0 * (object_box[:, 0] - 0.5)
    dense_feature = None
    if cam.dense_grid is not None:
        gh, gw = cam.dense_grid
        dense_feature = 0.3 * rng.normal(size=(T, gh, gw, D))
        dense_feature += _box_masks(object_box[:, :1], (gh, gw))[:, 0, ..., None] * object_identity[0]

    object_mask = _box_masks(object_box, spec.mask_size) & object_valid[..., None, None]
    part_mask = _box_masks(part_box, spec.mask_size) & part_valid[..., None, None]
    return SlotTree(
        scene_feature=scene_feature, scene_box=np.tile(np.array([0, 0, 1, 1], np.float32), (T, 1)),
        object_feature=object_feature * object_valid[..., None], object_box=object_box * object_valid[..., None],
        object_valid=object_valid, part_feature=part_feature * part_valid[..., None],
        part_box=(part_box * part_valid[..., None]).astype(np.float32), part_valid=part_valid, part_parent=part_parent,
        object_mask=object_mask, part_mask=part_mask, dense_feature=dense_feature,
    )


def _box_masks(box: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(..., 4) boxes -> (..., h, w) masks of the cells whose centres lie inside the box."""
    h, w = size
    ys, xs = (np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w
    box = box[..., None, None, :]
    return (xs >= box[..., 0]) & (xs <= box[..., 2]) & (ys[:, None] >= box[..., 1]) & (ys[:, None] <= box[..., 3])
