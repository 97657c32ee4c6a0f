"""The encoder of a cache, rebuilt for online use: what a policy sees during evaluation is computed by the
same models, settings and code as what it was trained on.

A checkpoint carries its cache's `EncoderRecord` (settings, models, entities and, for simulator recordings,
the recording's simulator record); `OnlineEncoder` builds the encoder from it through the same builder
precompute uses (`pipeline.Pipeline`).
"""

from __future__ import annotations

import numpy as np

from hodor_schemas import EncoderRecord, HodorError, SlotTree

from .precompute_config import PrecomputeConfig
from .encoder import encode_lockstep
from .source_types import EpisodeStart
from .entities import slot_validity
from .pipeline import EntityPlan, Pipeline, make_extractor
from .simulators import open_replay


def _earlier_propagation(config: dict) -> bool:
    """Whether a recorded config tracked with label propagation as it was before labels were carried per pixel: its
    settings (under `propagation`, or under `tracker` in records older than the choice of tracker) lack `pixel_topk`.
    Online, such a record would get masks its cache never held, so it is refused rather than silently re-tracked."""
    settings = config.get("propagation", config.get("tracker"))
    return isinstance(settings, dict) and "pixel_topk" not in settings


class OnlineEncoder:
    def __init__(self, record: EncoderRecord, device: str = "cpu", read_objects: tuple[bool, ...] | None = None,
                 models_of: "OnlineEncoder | None" = None):
        """record: the encoder record of a checkpoint (`EncoderRecord.from_dict(policy.metadata["encoder"])`);
        read_objects: per entity, whether the policy reads its object or part slots
        (`PolicyConfig.object_slots_read`): only those get features, the others stay invalid. None: all.
        models_of: the encoder of another camera of the same record, whose models this one uses instead of
        loading its own (a camera's encoder differs only by the size its backbone sees it at)."""
        cfg = PrecomputeConfig.from_dict(record.config)
        cfg.device = str(device)
        if cfg.boxes_file and not cfg.redetect_every:
            raise HodorError("this checkpoint's cache took its first-frame boxes from a file: online encoding has no such boxes")
        if len(record.cameras) != 1:
            raise HodorError("online encoding renders one camera; this checkpoint was trained on several")
        if cfg.masks == "simulator" and record.simulator is None:
            raise HodorError("this checkpoint's cache took its masks from a simulator but records none: rebuild the cache with hodor precompute")
        if cfg.masks != "simulator" and cfg.tracker == "propagate" and _earlier_propagation(record.config):
            raise HodorError("this checkpoint's cache was tracked by the earlier, patch-level label propagation, which online "
                             "encoding no longer reproduces: precompute the cache again (`hodor precompute ... --overwrite`) and retrain")
        self.cfg = cfg
        self.record = record
        self.entities: list[str] = list(record.entities)
        self.camera = record.cameras[0]
        # The size precompute saw this camera at: frames of another size online still give training's patch grid.
        cfg.input_size = record.input_size_of(self.camera) or cfg.input_size
        # Online, frames come from the live simulator: the replay only renders masks.
        if models_of is None:
            replay = open_replay(record.simulator) if cfg.masks == "simulator" else None
            self.pipeline = Pipeline(cfg, EntityPlan(self.entities, {}, record.objects_mode), replay, read_objects)
            first = self.pipeline.encoder
        else:
            self.pipeline = models_of.pipeline
            first = self.pipeline.encoder.fork(self.pipeline.backbone.resized(cfg.input_size))
        self._named: dict[str, list[str]] = {task: list(names) for task, names in (record.task_entities or {}).items()}
        self._extract = None  # built for the first task precompute never saw
        self._encoders = {0: first}  # per environment slot (forks share the models)

    def active_for(self, task: str) -> np.ndarray:
        """(K,) bool: the slots a task involves. A task of the dataset gets the entities precompute named for it;
        only a new task asks the entity extractor (the LLM, where the cache used one), built when first needed."""
        if self.record.objects_mode != "task":
            return np.ones(len(self.entities), bool)
        if task not in self._named:
            self._extract = self._extract or make_extractor(self.cfg)
            self._named[task] = self._extract(task)
        return slot_validity(self.entities, self._named[task])

    def reset(self, frame: np.ndarray, task: str, extras: dict | None = None) -> dict[str, SlotTree]:
        """First frame (H, W, 3) uint8 of an episode -> {camera: tree}."""
        (trees,) = self.encode(frame[None], [task], [extras or {}])
        return trees

    def step(self, frame: np.ndarray, extras: dict | None = None) -> dict[str, SlotTree]:
        (trees,) = self.encode(frame[None], [None], [extras or {}])
        return trees

    def encode(self, frames: np.ndarray, tasks: list[str | None], extras: list[dict] | None = None,
               envs: list[int] | None = None) -> list[dict[str, SlotTree]]:
        """One frame of each of B environments stepped in lockstep: frames (B, H, W, 3) uint8 -> per environment
        {camera: tree}. tasks[i]: the task text where frame i is its episode's first, None where it continues
        one; envs: the environments' slots (default 0..B-1), each with its own tracks (an encoder forked from
        the first, on the same models); one backbone call covers the B frames."""
        envs = list(range(len(frames))) if envs is None else list(envs)
        extras = extras or [{} for _ in envs]
        for slot in envs:
            if slot not in self._encoders:
                self._encoders[slot] = self._encoders[0].fork()
        starts = [None if task is None else EpisodeStart(task=task, active=self.active_for(task)) for task in tasks]
        trees = encode_lockstep([self._encoders[slot] for slot in envs], frames, extras, starts)
        return [{self.camera: tree} for tree in trees]
