"""`hodor precompute`: a LeRobot dataset in, a Zarr cache of slot trees out, resumably.

The cache is created with every array preallocated; episodes are then encoded (episodes.py), one by one in
this process or by Ray workers (`--executor ray`, ray_executor.py), and each is marked done only after all of its
cameras are written. A run killed at any point and started again with
the same arguments skips the finished episodes and rewrites the unfinished one from scratch, so the
result is identical to an uninterrupted run's. A cache made with other settings is never touched
without --overwrite.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zarr

from hodor_schemas import (
    CacheError, CacheSpec, CameraSpec, EncoderRecord, FrameData, HodorError, InterruptedCacheError, Location, create_cache, field_path,
    is_cache, locate, open_cache, pack_cache,
)
from hodor_schemas.integrity import PER_FRAME, cache_damage, drop_chunks, every_chunk
from hodor_schemas.storage import writer_lock

from . import lerobot_io
from .boxes import BoxAnnotations
from .precompute_config import ExecutorConfig, PrecomputeConfig, fingerprint_of
from .entities import dataset_entities, slot_validity
from .episodes import EncodeJob, EpisodeEncoder
from .pipeline import EntityPlan, Pipeline, make_extractor
from .simulators import Replay, find_recording, open_replay

ALL_OBJECTS = "all"


@dataclass
class Summary:
    frames: int = 0
    episodes_done: int = 0
    episodes_skipped: int = 0
    seconds: float = 0.0
    stages: dict[str, float] = field(default_factory=dict)
    found: dict[str, dict[str, float]] = field(default_factory=dict)
    """camera -> entity -> fraction of frames (of episodes involving it) with a valid slot."""
    parts_per_object: dict[str, dict[str, float]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def plan_entities(src: lerobot_io.LeRobotSource, cfg: PrecomputeConfig, replay: Replay | None = None) -> EntityPlan:
    if cfg.objects == ALL_OBJECTS and cfg.masks == "simulator":
        entities = replay.all_objects()  # every simulator object, in its fixed order
        return EntityPlan(entities, {ep: np.ones(len(entities), bool) for ep in src.episodes}, mode="all")
    if cfg.objects == ALL_OBJECTS:
        entities = [f"object {i + 1}" for i in range(cfg.max_objects)]
        return EntityPlan(entities, {ep: np.ones(len(entities), bool) for ep in src.episodes}, mode="all")
    if cfg.objects:
        entities = list(dict.fromkeys(n.strip().lower() for n in cfg.objects.split(",") if n.strip()))
        if not entities:
            raise HodorError("`objects` is empty: name objects like `objects` 'red block,blue bowl' or use `objects` all")
        return EntityPlan(entities, {ep: np.ones(len(entities), bool) for ep in src.episodes}, mode="named")
    tasks = {ep: lerobot_io.episode_task(src, ep) for ep in src.episodes}
    missing = [ep for ep, task in tasks.items() if not task.strip()]
    if missing:
        raise HodorError(f"episode {missing[0]} has no task text to name objects from: pass `objects` 'a,b' (or `objects` all)")
    entities, per_task = dataset_entities(list(dict.fromkeys(tasks.values())), make_extractor(cfg))
    if not entities:
        raise HodorError("no objects could be named from the task texts: pass `objects` 'a,b'")
    return EntityPlan(entities, {ep: slot_validity(entities, per_task[tasks[ep]]) for ep in src.episodes}, per_task=per_task)


def _frame_size(src: lerobot_io.LeRobotSource, camera: str) -> tuple[int, int]:
    feature = src.meta.features[camera]
    names, shape = feature.get("names") or [], feature["shape"]
    if names and names[0] in ("channel", "channels"):
        return int(shape[1]), int(shape[2])
    return int(shape[0]), int(shape[1])


def _camera_spec(backbone, camera: str, frame_size: tuple[int, int], store_dense: bool) -> CameraSpec:
    """A camera's slot shapes and the size its frames are seen at, which depends on their aspect ratio."""
    return CameraSpec(
        key=camera, scene_dim=backbone.scene_dim, slot_dim=backbone.slot_dim, image_size=frame_size,
        input_size=backbone.input_size_for(frame_size), dense_grid=backbone.grid_for(frame_size) if store_dense else None,
    )


def _simulator_record(src: lerobot_io.LeRobotSource, required: bool) -> dict | None:
    """The recording's simulator record (simulator, camera, image size, task) when an installed simulator
    recorded the dataset, else None; simulator masks and rendered frames require one."""
    record = find_recording(src.root)
    if record is None:
        if required:
            raise HodorError(
                f"{src.root} was not recorded by an installed simulator (such as `hodor sim record`): the offline "
                "preset re-renders stored simulator states; use `preset` paper for other datasets"
            )
        return None
    if required and src.cameras != [record["camera_key"]]:
        raise HodorError(f"the simulator renders camera {record['camera_key']} only: pass `cameras` {record['camera_key']}")
    return record


def _resumable(out: Location, fingerprint: str, overwrite: bool) -> bool:
    """Whether `out` holds this very cache, unfinished or finished, to resume. Refuses (untouched) a cache made
    otherwise, unless --overwrite, and anything that is not a cache even with it; touches nothing either way. Asking whether
    `out` exists also checks that its store can be reached (bucket, credentials), before any model loads."""
    if out.exists() and overwrite and not is_cache(out):
        raise HodorError(f"{out} holds files that are not a hodor cache: `overwrite` replaces caches only, so choose another `out`")
    if not out.exists() or overwrite:
        return False
    try:
        root = open_cache(out, require_complete=False)
    except InterruptedCacheError:
        return False  # nothing in it was finished: it is made again
    except CacheError:
        raise HodorError(f"{out} exists and is not a resumable hodor cache: choose another `out` or pass `overwrite`") from None
    if root.attrs.get("fingerprint") != fingerprint:
        raise HodorError(
            f"{out} holds a cache made with other settings (or another dataset, episodes or cameras): "
            "pass `overwrite` to replace it, or choose another `out`"
        )
    return True


def run_precompute(
    dataset: str, out: str | Path, cfg: PrecomputeConfig, root: str | None = None, episodes: list[int] | None = None,
    cameras: list[str] | None = None, overwrite: bool = False, echo=print, executor: ExecutorConfig | None = None,
) -> Summary:
    start_time = time.perf_counter()
    out = locate(out)  # a local path or an fsspec URL
    src = lerobot_io.open_lerobot(dataset, root, episodes, cameras)
    sim_record = _simulator_record(src, required=cfg.uses_simulator)
    # The simulator is built once, for simulator masks and rendered frames alike.
    replay = open_replay(sim_record) if cfg.uses_simulator else None
    plan = plan_entities(src, cfg, replay)
    boxes = BoxAnnotations.load(cfg.boxes_file) if cfg.boxes_file else None
    frames = lerobot_io.read_frame_table(src)
    lerobot_io.check_finite(frames, dataset)
    lengths = [int(src.meta.episodes[ep]["length"]) for ep in src.episodes]
    identity = {
        "config": cfg.identity(), "dataset": src.describe(), "episodes": src.episodes, "cameras": src.cameras, "entities": plan.entities,
    }
    fingerprint = fingerprint_of(identity)
    with writer_lock(out):  # one writer per cache: a second precompute on it stops before it reads or removes anything
        resume = _resumable(out, fingerprint, overwrite)
        # Models load before anything is written, so a model that cannot load leaves the output as it was.
        pipeline = Pipeline(cfg, plan, replay)
        if resume:
            root_group = zarr.open_group(out.store(), mode="r+")
            if root_group["episodes/done"][:].all() and not root_group.attrs.get("packed"):
                # Killed while packing (it starts once every episode is done): finish that first, as it resumes from
                # any point, so that a copy half written beside its original, or an original half replaced by its
                # copy, is not taken for damage of the episodes; the check below then reads the packed cache whole.
                pack_cache(out)
                root_group = zarr.open_group(out.store(), mode="r+")
            packed = bool(root_group.attrs.get("packed"))
            if _mark_damaged(root_group, frames, out, echo) and packed and executor is not None and executor.executor != "local":
                # Packed chunks hold rows of several episodes: workers re-encoding them side by side would race on them.
                echo("repairing in this process: the cache's packed chunks are shared by episodes")
                executor = None
        else:
            out.remove()
            spec = CacheSpec(
                episodes=tuple(src.episodes), lengths=tuple(lengths), entities=tuple(plan.entities), max_parts=cfg.parts.max_parts,
                cameras=tuple(_camera_spec(pipeline.backbone, cam, _frame_size(src, cam), cfg.store_dense) for cam in src.cameras),
                action_dim=frames.action.shape[1], state_dim=frames.state.shape[1],
                privileged_dim=frames.privileged.shape[1], mask_size=tuple(cfg.mask_size),
            )
            # The simulator record tells evaluation how to render exactly the frames and masks training saw.
            record = EncoderRecord(
                **spec.layout_attrs(), config=cfg.to_dict(), models=pipeline.models, objects_mode=plan.mode, preset=cfg.preset,
                for_results=cfg.for_results, dataset=src.describe(), simulator=sim_record, task_entities=plan.per_task,
            )
            attrs = {
                **record.to_dict(), "fingerprint": fingerprint,
                "episode_tasks": [lerobot_io.episode_task(src, ep) for ep in src.episodes],
                "episode_active": {str(ep): plan.active[ep].tolist() for ep in src.episodes},
                "created_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "packed": False,  # until pack_cache ends: readers refuse the cache before (layout.open_cache)
            }
            if not cfg.for_results:
                attrs["not_for_results"] = "made with randomly initialised models (tiny-random): plumbing only, not a result"
            root_group = create_cache(out, spec, frames, attrs)

        # The dataset by repo id and folder and the cache by its absolute place, which open in any working directory (a
        # local folder and a hub dataset alike).
        job = EncodeJob(src.repo_id, str(src.root.resolve()), out.absolute, src.episodes, src.cameras, cfg, plan, boxes, sim_record)
        summary = _encode_all(EpisodeEncoder(job, src, root_group, pipeline, replay), executor or ExecutorConfig(), echo)
        with pipeline.timer("pack"):
            pack_cache(out)  # every episode is done: rechunk for fast reading
        summary.seconds = time.perf_counter() - start_time
        summary.stages = dict(pipeline.timer.seconds)
        return summary


def _mark_damaged(root_group: zarr.Group, frames: FrameData, out: Location, echo) -> bool:
    """Find the damage of the cache to resume (a finished one: every chunk listed and read; an unfinished one: the
    chunks of its done episodes listed), rewrite the frame arrays it touches from the dataset and mark the episodes
    whose slots it touches not done, so that they are encoded again. Whether anything was damaged."""
    damage = cache_damage(root_group, read=bool(root_group.attrs.get("packed")))
    for d in damage:
        if not d.array.startswith(PER_FRAME):
            raise HodorError(f"{out} is damaged beyond its episodes ({d.describe(root_group)}): rebuild it with `overwrite`")
        echo(f"repairing: {d.describe(root_group)}")
        drop_chunks(root_group, d)
        if d.array.startswith("frames/"):  # from the dataset, as the cache was created
            name = d.array.removeprefix("frames/")
            array = root_group[d.array]
            every_chunk(array)[...] = np.asarray(getattr(frames, name)).astype(array.dtype).reshape(array.shape)
        else:
            for pos in d.episodes:
                root_group["episodes/done"][pos] = False
    if damage:
        root_group.attrs["packed"] = False  # readers refuse the cache until the repaired one is packed again
    return bool(damage)


def _encode_all(encoder: EpisodeEncoder, executor: ExecutorConfig, echo) -> Summary:
    from tqdm import tqdm

    root_group, src = encoder.root_group, encoder.src
    summary = Summary()
    todo = [pos for pos, finished in enumerate(root_group["episodes/done"][:]) if not finished]
    summary.episodes_skipped = len(src.episodes) - len(todo)
    if summary.episodes_skipped:
        echo(f"resuming: {summary.episodes_skipped} of {len(src.episodes)} episodes already done")
    lengths = root_group["episodes/length"][:]
    bar = tqdm(total=int(sum(lengths[p] for p in todo)) * len(src.cameras), unit="frame", desc="precompute", dynamic_ncols=True)
    try:
        if executor.executor == "ray":
            from .ray_executor import encode_on_ray  # Ray is an optional extra: imported only when asked for

            results = encode_on_ray(encoder.job, todo, executor, encoder.pipeline.timer, bar.update)
        else:
            results = [encoder.encode(pos, bar.update) for pos in todo]
    finally:
        bar.close()
    for result in sorted(results, key=lambda r: r.position):  # warnings in episode order, whichever finished first
        summary.warnings += result.warnings
        summary.episodes_done += 1
        summary.frames += result.frames
    _slot_statistics(root_group, src, encoder.job.plan, summary)
    return summary


def _slot_statistics(root_group, src, plan: EntityPlan, summary: Summary) -> None:
    """How often each object was valid (over the frames of episodes involving it) and its parts per frame."""
    ep_of_row = np.repeat(np.arange(len(src.episodes)), root_group["episodes/length"][:])
    active = np.stack([plan.active[ep] for ep in src.episodes])[ep_of_row]  # (T, K)
    m = int(root_group.attrs["max_parts"])
    for cam in src.cameras:
        valid = root_group[field_path(cam, "object_valid")][:]  # (T, K)
        parts = root_group[field_path(cam, "part_valid")][:].reshape(len(valid), len(plan.entities), m)  # (T, K, M)
        summary.found[cam] = {}
        summary.parts_per_object[cam] = {}
        for k, name in enumerate(plan.entities):
            rows = active[:, k]
            summary.found[cam][name] = float(valid[rows, k].mean()) if rows.any() else float("nan")
            present = rows & valid[:, k]
            summary.parts_per_object[cam][name] = float(parts[present, k].sum(1).mean()) if present.any() else 0.0
