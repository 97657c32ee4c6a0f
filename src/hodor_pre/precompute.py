"""`hodor precompute`: a LeRobot dataset in, a Zarr cache of slot trees out, resumably.

The cache is created with every array preallocated; episodes are then encoded one by one and each is
marked done only after all of its cameras are written. A run killed at any point and started again with
the same arguments skips the finished episodes and rewrites the unfinished one from scratch, so the
result is identical to an uninterrupted run's. A cache made with other settings is never touched
without --overwrite.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import zarr

from hodor_schemas import (
    CacheError, CacheSpec, CameraSpec, EncoderRecord, HodorError, InterruptedCacheError, create_cache, episode_rows, field_path,
    open_cache, pack_cache, write_tree,
)

from . import lerobot_io
from .boxes import BoxAnnotations
from .config import PrecomputeConfig, fingerprint_of
from .encoder import EpisodeStart
from .entities import dataset_entities, slot_validity
from .pipeline import EntityPlan, Pipeline, make_extractor
from .replay import STATE_KEY, Replay, find_recording, open_replay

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
            raise HodorError("--objects is empty: name objects like --objects 'red block,blue bowl' or use --objects all")
        return EntityPlan(entities, {ep: np.ones(len(entities), bool) for ep in src.episodes}, mode="named")
    tasks = {ep: lerobot_io.episode_task(src, ep) for ep in src.episodes}
    missing = [ep for ep, task in tasks.items() if not task.strip()]
    if missing:
        raise HodorError(f"episode {missing[0]} has no task text to name objects from: pass --objects 'a,b' (or --objects all)")
    entities, per_task = dataset_entities(list(dict.fromkeys(tasks.values())), make_extractor(cfg))
    if not entities:
        raise HodorError("no objects could be named from the task texts: pass --objects 'a,b'")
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
                "preset re-renders stored simulator states; use --preset paper for other datasets"
            )
        return None
    if required and src.cameras != [record["camera_key"]]:
        raise HodorError(f"the simulator renders camera {record['camera_key']} only: pass --cameras {record['camera_key']}")
    return record


def _resumable(out: Path, fingerprint: str, overwrite: bool) -> bool:
    """Whether `out` holds this very cache, unfinished or finished, to resume. Refuses (untouched) a cache made
    otherwise and anything that is not a cache, unless --overwrite; touches nothing either way."""
    if not out.exists() or overwrite:
        return False
    try:
        root = open_cache(out, require_complete=False)
    except InterruptedCacheError:
        return False  # nothing in it was finished: it is made again
    except CacheError:
        raise HodorError(f"{out} exists and is not a resumable hodor cache: choose another --out or pass --overwrite") from None
    if root.attrs.get("fingerprint") != fingerprint:
        raise HodorError(
            f"{out} holds a cache made with other settings (or another dataset, episodes or cameras): "
            "pass --overwrite to replace it, or choose another --out"
        )
    return True


def run_precompute(
    dataset: str, out: str | Path, cfg: PrecomputeConfig, root: str | None = None, episodes: list[int] | None = None,
    cameras: list[str] | None = None, overwrite: bool = False, echo=print,
) -> Summary:
    start_time = time.perf_counter()
    out = Path(out)
    src = lerobot_io.open_lerobot(dataset, root, episodes, cameras)
    sim_record = _simulator_record(src, required=cfg.uses_simulator)
    # The simulator is built once, for simulator masks and rendered frames alike.
    replay = open_replay(sim_record) if cfg.uses_simulator else None
    plan = plan_entities(src, cfg, replay)
    boxes = BoxAnnotations.load(cfg.boxes_file) if cfg.boxes_file else None
    frames = lerobot_io.read_frame_table(src)
    lengths = [int(src.meta.episodes[ep]["length"]) for ep in src.episodes]
    identity = {
        "config": cfg.identity(), "dataset": src.describe(), "episodes": src.episodes, "cameras": src.cameras, "entities": plan.entities,
    }
    fingerprint = fingerprint_of(identity)
    resume = _resumable(out, fingerprint, overwrite)
    # Models load before anything is written, so a model that cannot load leaves the output as it was.
    pipeline = Pipeline(cfg, plan, replay)
    if resume:
        root_group = zarr.open_group(str(out), mode="r+")
    else:
        if out.exists():
            shutil.rmtree(out) if out.is_dir() else out.unlink()
        spec = CacheSpec(
            episodes=tuple(src.episodes), lengths=tuple(lengths), entities=tuple(plan.entities), max_parts=cfg.parts.max_parts,
            cameras=tuple(_camera_spec(pipeline.backbone, cam, _frame_size(src, cam), cfg.store_dense) for cam in src.cameras),
            action_dim=frames.action.shape[1], state_dim=frames.state.shape[1], mask_size=tuple(cfg.mask_size),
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
        }
        if not cfg.for_results:
            attrs["not_for_results"] = "made with randomly initialised models (tiny-random): plumbing only, not a result"
        root_group = create_cache(out, spec, frames, attrs)

    summary = _encode_all(src, root_group, pipeline, replay, plan, boxes, cfg, echo)
    with pipeline.timer("pack"):
        pack_cache(out)  # every episode is done: rechunk for fast reading
    summary.seconds = time.perf_counter() - start_time
    summary.stages = dict(pipeline.timer.seconds)
    return summary


def _encode_all(
    src, root_group, pipeline: Pipeline, replay: Replay | None, plan: EntityPlan, boxes, cfg: PrecomputeConfig, echo
) -> Summary:
    from tqdm import tqdm

    summary = Summary()
    done = root_group["episodes/done"]
    todo = [pos for pos, finished in enumerate(done[:]) if not finished]
    summary.episodes_skipped = len(src.episodes) - len(todo)
    if summary.episodes_skipped:
        echo(f"resuming: {summary.episodes_skipped} of {len(src.episodes)} episodes already done")
    lengths = root_group["episodes/length"][:]
    timestamps = root_group["frames/timestamp"]
    renderer = replay.frames() if cfg.frames == "render" else None
    bar = tqdm(total=int(sum(lengths[p] for p in todo)) * len(src.cameras), unit="frame", desc="precompute", dynamic_ncols=True)
    try:
        for pos in todo:
            ep = src.episodes[pos]
            rows = episode_rows(root_group, pos)
            states = lerobot_io.read_column(src, ep, STATE_KEY) if cfg.uses_simulator else None
            for cam in src.cameras:
                if renderer is not None:
                    with pipeline.timer("render_frames"):
                        images = np.stack([renderer.render(s) for s in states])
                else:
                    with pipeline.timer("decode"):
                        images = lerobot_io.decode_frames(src, ep, cam, timestamps[rows])
                episode = EpisodeStart(
                    task=lerobot_io.episode_task(src, ep), active=plan.active[ep],
                    boxes=boxes.boxes(ep, cam, plan.entities, images.shape[1:3]) if boxes else None,
                )
                extras = [{STATE_KEY: s} for s in states] if states is not None else None
                torch.manual_seed(cfg.seed + ep)
                tree = pipeline.encoder.encode_episode(images, episode, extras, batch_size=cfg.batch_size, progress=bar.update)
                for name in pipeline.source.missing:
                    summary.warnings.append(f"{name!r} not found on the first frame of episode {ep} ({cam}): its slots are invalid")
                with pipeline.timer("write"):
                    write_tree(root_group, cam, rows, tree)
            done[pos] = True  # the completion mark goes last
            summary.episodes_done += 1
            summary.frames += int(lengths[pos])
    finally:
        bar.close()
    _slot_statistics(root_group, src, plan, summary)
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
