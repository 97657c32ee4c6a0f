"""The encoder of a cache, rebuilt for online use: what a policy sees during evaluation is computed by the
same models, settings and code as what it was trained on.

A checkpoint records its cache's encoder settings (`config`), models, entities and, for simulator
datasets, the camera (`simulator`); `OnlineEncoder` rebuilds the precompute pipeline from them.
"""

from __future__ import annotations

import numpy as np

from hodor_schemas import HodorError, SlotTree

from .config import PrecomputeConfig
from .encoder import EpisodeStart
from .entities import slot_validity
from .precompute import EntityPlan, Pipeline, make_extractor


class OnlineEncoder:
    def __init__(self, encoder_meta: dict, device: str = "cpu"):
        """encoder_meta: the `encoder` record of a checkpoint (the cache attributes training copied)."""
        try:
            cfg = PrecomputeConfig.from_dict(encoder_meta["config"])
        except (KeyError, TypeError) as exc:
            raise HodorError(f"the checkpoint's encoder record is incomplete ({exc}): it was not trained on a hodor cache") from None
        cfg.device = device
        if cfg.boxes_file and not cfg.redetect_every:
            raise HodorError("this checkpoint's cache took its first-frame boxes from a file: online encoding has no such boxes")
        self.cfg = cfg
        self.entities: list[str] = list(encoder_meta["entities"])
        self.mode: str = encoder_meta.get("objects_mode", "task")
        self.cameras: list[str] = list(encoder_meta["cameras"])
        if len(self.cameras) != 1:
            raise HodorError("online encoding renders one camera; this checkpoint was trained on several")
        self.simulator: dict | None = encoder_meta.get("simulator")
        self.pipeline = Pipeline(cfg, EntityPlan(self.entities, {}, self.mode), self.simulator)
        self._extract = make_extractor(cfg) if self.mode == "task" else None

    def active_for(self, task: str) -> np.ndarray:
        """(K,) bool: the slots a task involves, decided as precompute decided them."""
        if self._extract is None:
            return np.ones(len(self.entities), bool)
        return slot_validity(self.entities, self._extract(task))

    def reset(self, frame: np.ndarray, task: str, extras: dict | None = None) -> dict[str, SlotTree]:
        """First frame (H, W, 3) uint8 of an episode -> {camera: tree}."""
        tree = self.pipeline.encoder.reset(frame, EpisodeStart(task=task, active=self.active_for(task)), extras)
        return {self.cameras[0]: tree}

    def step(self, frame: np.ndarray, extras: dict | None = None) -> dict[str, SlotTree]:
        return {self.cameras[0]: self.pipeline.encoder.step(frame, extras)}
