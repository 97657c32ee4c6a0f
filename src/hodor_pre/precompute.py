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

from hodor_schemas import CacheError, CacheSpec, CameraSpec, HodorError, create_cache, episode_rows, open_cache, pack_cache, write_tree

from . import lerobot_io
from .backbone import load_backbone
from .boxes import BoxAnnotations
from .config import PrecomputeConfig, fingerprint_of
from .detection import load_detector
from .encoder import EpisodeStart, SlotTreeEncoder, StageTimer
from .entities import LLMEntityExtractor, dataset_entities, extract_entities, slot_validity
from .segmentation import FrameSegmenter, load_sam
from .sim_source import SIM_STATE, SimulatorSource
from .sources import SamTrackSource

ALL_OBJECTS = "all"


@dataclass
class EntityPlan:
    """Slot order for the dataset and, per episode, which slots its task involves."""

    entities: list[str]
    active: dict[int, np.ndarray]  # episode -> (K,) bool
    mode: str = "task"
    """`task` (named from each task's text), `named` (--objects a,b) or `all` (no task conditioning: every
    simulator object, or with SAM masks every object SAM proposes on the first frame)."""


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


def make_extractor(cfg: PrecomputeConfig):
    """The entity extractor the settings name: the built-in rules, or an LLM with the paper's prompt."""
    return LLMEntityExtractor.from_pretrained(cfg.entity_model, device=cfg.device) if cfg.entity_model else extract_entities


def plan_entities(src: lerobot_io.LeRobotSource, cfg: PrecomputeConfig) -> EntityPlan:
    if cfg.objects == ALL_OBJECTS and cfg.masks == "simulator":
        from hodor_sim.objects import KITCHEN_OBJECTS

        entities = list(KITCHEN_OBJECTS)  # every simulator object, in its fixed order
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
    return EntityPlan(entities, {ep: slot_validity(entities, per_task[tasks[ep]]) for ep in src.episodes})


def _frame_size(src: lerobot_io.LeRobotSource, camera: str) -> tuple[int, int]:
    feature = src.meta.features[camera]
    names, shape = feature.get("names") or [], feature["shape"]
    if names and names[0] in ("channel", "channels"):
        return int(shape[1]), int(shape[2])
    return int(shape[0]), int(shape[1])


class Pipeline:
    """The models, loaded once, and the encoder built on them."""

    def __init__(self, cfg: PrecomputeConfig, plan: EntityPlan, sim_meta: dict | None = None):
        """sim_meta: the recording's metadata (camera, image size), needed for simulator masks or frames."""
        torch.manual_seed(cfg.seed)
        self.timer = StageTimer()
        self.models: dict[str, dict] = {}
        with self.timer("load_models"):
            # The kitchen's MuJoCo model, built once for both simulator masks and rendered frames.
            self.sim_model = _kitchen_model(sim_meta) if cfg.uses_simulator else None
            self.backbone = load_backbone(cfg.backbone, cfg.device, cfg.input_size, seed=cfg.seed)
            self.models["backbone"] = self.backbone.provenance.as_dict()
            self.source = self._simulator_source(sim_meta, plan) if cfg.masks == "simulator" else self._sam_source(cfg, plan)
        self.encoder = SlotTreeEncoder(
            self.backbone, self.source, len(plan.entities), cfg.parts, cfg.mask_size, cfg.store_dense, timer=self.timer
        )

    def _sam_source(self, cfg: PrecomputeConfig, plan: EntityPlan) -> SamTrackSource:
        sam, provenance = load_sam(cfg.sam, cfg.device, seed=cfg.seed + 1)
        self.models["sam"] = provenance.as_dict()
        detector = None
        propose = plan.mode == "all"  # SAM's first-frame proposals fill the slots
        if not propose and (cfg.boxes_file is None or cfg.redetect_every):
            detector = load_detector(cfg.detector, cfg.device, cfg.box_threshold, seed=cfg.seed + 2)
            self.models["detector"] = detector.provenance.as_dict()
        return SamTrackSource(
            FrameSegmenter(sam, cfg.auto_masks), cfg.tracker, plan.entities, detector,
            propose=propose, redetect_every=cfg.redetect_every, proposal_inside=cfg.parts.inside, timer=self.timer,
        )

    def _simulator_source(self, meta: dict, plan: EntityPlan) -> SimulatorSource:
        from hodor_sim.kitchen import CameraConfig
        from hodor_sim.objects import KitchenMasks

        self.models["masks"] = {"id": "mujoco-segmentation", "env": meta["env"], **meta["versions"]}
        masks = KitchenMasks(self.sim_model, plan.entities, CameraConfig.from_dict(meta["camera"]), meta["image_size"])
        return SimulatorSource(masks, timer=self.timer)


def _kitchen_model(meta: dict):
    from hodor_sim.kitchen import KitchenEnv

    return KitchenEnv(task=meta["task"], render=False).model  # only the model is needed, to render states


def _simulator_meta(src: lerobot_io.LeRobotSource, required: bool) -> dict | None:
    """The recording's metadata when `hodor sim record` made the dataset (camera, image size, task), else None;
    simulator masks and rendered frames require it."""
    from hodor_sim import SIM_META

    if not required and not (src.root / SIM_META).is_file():
        return None
    from hodor_sim.record import read_sim_meta

    meta = read_sim_meta(src.root)
    if required and src.cameras != [meta["camera_key"]]:
        raise HodorError(f"the simulator renders camera {meta['camera_key']} only: pass --cameras {meta['camera_key']}")
    return meta


def _resumable(out: Path, fingerprint: str, overwrite: bool) -> bool:
    """Whether `out` holds this very cache, unfinished or finished, to resume. Refuses (untouched) a cache made
    otherwise and anything that is not a cache, unless --overwrite; touches nothing either way."""
    if not out.exists() or overwrite:
        return False
    try:
        root = open_cache(out, require_complete=False)
    except CacheError as exc:
        if "interrupted while being created" in str(exc):
            return False  # nothing in it was finished: it is made again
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
    plan = plan_entities(src, cfg)
    boxes = BoxAnnotations.load(cfg.boxes_file) if cfg.boxes_file else None
    frames = lerobot_io.read_frame_table(src)
    lengths = [int(src.meta.episodes[ep]["length"]) for ep in src.episodes]
    identity = {
        "config": cfg.to_dict(), "dataset": src.describe(), "episodes": src.episodes, "cameras": src.cameras, "entities": plan.entities,
    }
    fingerprint = fingerprint_of(identity)
    resume = _resumable(out, fingerprint, overwrite)
    sim_meta = _simulator_meta(src, required=cfg.uses_simulator)
    # Models load before anything is written, so a model that cannot load leaves the output as it was.
    pipeline = Pipeline(cfg, plan, sim_meta)
    if resume:
        root_group = zarr.open_group(str(out), mode="r+")
    else:
        if out.exists():
            shutil.rmtree(out) if out.is_dir() else out.unlink()
        spec = CacheSpec(
            episodes=tuple(src.episodes), lengths=tuple(lengths), entities=tuple(plan.entities), max_parts=cfg.parts.max_parts,
            cameras=tuple(
                CameraSpec(
                    key=cam, scene_dim=pipeline.backbone.scene_dim, slot_dim=pipeline.backbone.slot_dim,
                    image_size=_frame_size(src, cam), dense_grid=pipeline.backbone.grid if cfg.store_dense else None,
                )
                for cam in src.cameras
            ),
            action_dim=frames.action.shape[1], state_dim=frames.state.shape[1], mask_size=tuple(cfg.mask_size),
        )
        attrs = {
            "fingerprint": fingerprint, "config": cfg.to_dict(), "preset": cfg.preset, "for_results": cfg.for_results,
            "models": pipeline.models, "dataset": src.describe(),
            "episode_tasks": [lerobot_io.episode_task(src, ep) for ep in src.episodes],
            "episode_active": {str(ep): plan.active[ep].tolist() for ep in src.episodes},
            "objects_mode": plan.mode,
            "created_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        if sim_meta is not None:
            attrs["simulator"] = sim_meta  # camera and image size, so that evaluation renders what training saw
        if not cfg.for_results:
            attrs["not_for_results"] = "made with randomly initialised models (tiny-random): plumbing only, not a result"
        root_group = create_cache(out, spec, frames, attrs)

    summary = _encode_all(src, root_group, pipeline, plan, boxes, cfg, echo)
    with pipeline.timer("pack"):
        pack_cache(out)  # every episode is done: rechunk for fast reading
    summary.seconds = time.perf_counter() - start_time
    summary.stages = dict(pipeline.timer.seconds)
    return summary


def _encode_all(src, root_group, pipeline: Pipeline, plan: EntityPlan, boxes, cfg: PrecomputeConfig, echo) -> Summary:
    from tqdm import tqdm

    summary = Summary()
    done = root_group["episodes/done"]
    todo = [pos for pos, finished in enumerate(done[:]) if not finished]
    summary.episodes_skipped = len(src.episodes) - len(todo)
    if summary.episodes_skipped:
        echo(f"resuming: {summary.episodes_skipped} of {len(src.episodes)} episodes already done")
    lengths = root_group["episodes/length"][:]
    timestamps = root_group["frames/timestamp"]
    renderer = None
    if cfg.frames == "render":
        from hodor_sim.kitchen import CameraConfig
        from hodor_sim.objects import KitchenFrames

        meta = root_group.attrs["simulator"]
        renderer = KitchenFrames(pipeline.sim_model, CameraConfig.from_dict(meta["camera"]), meta["image_size"])
    bar = tqdm(total=int(sum(lengths[p] for p in todo)) * len(src.cameras), unit="frame", desc="precompute", dynamic_ncols=True)
    try:
        for pos in todo:
            ep = src.episodes[pos]
            rows = episode_rows(root_group, pos)
            states = lerobot_io.read_column(src, ep, SIM_STATE) if cfg.uses_simulator else None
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
                extras = [{SIM_STATE: s} for s in states] if states is not None else None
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
        valid = root_group[f"cameras/{cam}/objects/valid"][:]  # (T, K)
        parts = root_group[f"cameras/{cam}/parts/valid"][:].reshape(len(valid), len(plan.entities), m)  # (T, K, M)
        summary.found[cam] = {}
        summary.parts_per_object[cam] = {}
        for k, name in enumerate(plan.entities):
            rows = active[:, k]
            summary.found[cam][name] = float(valid[rows, k].mean()) if rows.any() else float("nan")
            present = rows & valid[:, k]
            summary.parts_per_object[cam][name] = float(parts[present, k].sum(1).mean()) if present.any() else 0.0
