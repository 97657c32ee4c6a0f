"""One episode of a cache encoded and written: the unit of work of `hodor precompute`, whichever executor runs it.

While a cache is unfinished its per-camera arrays are chunked one frame along T (hodor_schemas.cache_layout), so an
episode's rows are chunks of its own: episodes can be encoded in any order and by several processes at once, each
writing only its own rows. `episodes/done[pos]` is set only after every camera of the episode is written; it is the
job's ledger: a rerun skips the episodes marked done, and an episode started again (after an interruption, or a
retry of a worker that died) is rewritten from scratch, its slots seeded per episode, so the result does not depend
on which process encoded it or how often.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import zarr

from hodor_schemas import CacheError, episode_rows, locate, write_tree
from hodor_schemas.integrity import chunk_damage

from . import lerobot_io
from .boxes import BoxAnnotations
from .precompute_config import PrecomputeConfig
from .source_types import EpisodeStart
from .pipeline import EntityPlan, Pipeline
from .simulators import STATE_KEY, Replay, open_replay


@dataclass(frozen=True)
class EncodeJob:
    """What encoding a cache's episodes needs, as plain data: the dataset and cache by name, the settings and the
    plan the driver made. A worker process opens the dataset, the simulator and the models from it
    (`EpisodeEncoder.open`), so every opened object is made where it is used."""

    dataset: str
    """`--dataset` as given: a folder, or a hub repo id with `root`."""
    root: str | None
    out: str
    """The cache the driver created: an absolute local path or an fsspec URL (`Location.absolute`)."""
    episodes: list[int]
    """The cache's episodes (dataset indices), in the order of its episodes/index."""
    cameras: list[str]
    cfg: PrecomputeConfig
    plan: EntityPlan
    boxes: BoxAnnotations | None
    sim_record: dict | None
    """The recording's simulator record (`cfg.uses_simulator`), from which the simulator is rebuilt."""


@dataclass
class EpisodeResult:
    """What encoding one episode reports."""

    position: int
    """Its position in the cache's episodes/index."""
    frames: int
    """Its frames (per camera)."""
    warnings: list[str]
    """Objects not found on its first frame, per camera."""


class EpisodeEncoder:
    """Encodes episodes of one cache, with the models loaded once."""

    def __init__(self, job: EncodeJob, src: lerobot_io.LeRobotSource, root_group: zarr.Group, pipeline: Pipeline,
                 replay: Replay | None) -> None:
        self.job, self.src, self.root_group, self.pipeline = job, src, root_group, pipeline
        self.renderer = replay.frames() if job.cfg.frames == "render" else None
        self.timestamps = root_group["frames/timestamp"]

    @classmethod
    def open(cls, job: EncodeJob) -> "EpisodeEncoder":
        """Open everything the job names, for a process other than the one that created the cache. The cache is opened
        in mode r+: it is written, never created or resized."""
        src = lerobot_io.open_lerobot(job.dataset, job.root, job.episodes, job.cameras)
        replay = open_replay(job.sim_record) if job.cfg.uses_simulator else None
        pipeline = Pipeline(job.cfg, job.plan, replay)
        return cls(job, src, zarr.open_group(locate(job.out).store(), mode="r+"), pipeline, replay)

    def encode(self, pos: int, progress=None) -> EpisodeResult:
        """Encode and write the episode at position `pos`, then mark it done; `progress(n)` after every n frames."""
        cfg, plan, boxes, pipeline, src = self.job.cfg, self.job.plan, self.job.boxes, self.pipeline, self.src
        ep = src.episodes[pos]
        rows = episode_rows(self.root_group, pos)
        states = lerobot_io.read_column(src, ep, STATE_KEY) if cfg.uses_simulator else None
        warnings = []
        for cam in src.cameras:
            if self.renderer is not None:
                with pipeline.timer("render_frames"):
                    images = np.stack([self.renderer.render(s) for s in states])
            else:
                with pipeline.timer("decode"):
                    images = lerobot_io.decode_frames(src, ep, cam, self.timestamps[rows])
            episode = EpisodeStart(
                task=lerobot_io.episode_task(src, ep), active=plan.active[ep],
                boxes=boxes.boxes(ep, cam, plan.entities, images.shape[1:3]) if boxes else None,
            )
            extras = [{STATE_KEY: s} for s in states] if states is not None else None
            torch.manual_seed(cfg.seed + ep)
            tree = pipeline.encoder.encode_episode(images, episode, extras, batch_size=cfg.batch_size, progress=progress)
            for name in pipeline.source.missing:
                warnings.append(f"{name!r} not found on the first frame of episode {ep} ({cam}): its slots are invalid")
            with pipeline.timer("write"):
                write_tree(self.root_group, cam, rows, tree)
        damage = chunk_damage(self.root_group, [pos])
        if damage:  # written, yet not in the store: the store dropped it
            raise CacheError(f"{self.job.out}: after episode {ep} was written, {damage[0].describe(self.root_group)}: check the "
                             "storage and re-run the same hodor precompute command")
        self.root_group["episodes/done"][pos] = True  # the completion mark goes last
        return EpisodeResult(pos, rows.stop - rows.start, warnings)
