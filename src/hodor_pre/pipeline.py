"""The encoder a cache's settings describe, built from them: the one builder that precompute (batched over
episodes) and the online encoder (frame by frame during evaluation) share, so both compute the same slots.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .backbone import load_backbone
from .precompute_config import PrecomputeConfig
from .detection import load_detector
from .encoder import SlotTreeEncoder
from .source_types import StageTimer
from .entities import LLMEntityExtractor, extract_entities
from .simulators import Replay
from .segmentation import FrameSegmenter, load_sam
from .sim_source import SimulatorSource
from .sources import SamTrackSource
from .trackers import build_tracker


@dataclass
class EntityPlan:
    """Slot order for the dataset and, per episode, which slots its task involves."""

    entities: list[str]
    active: dict[int, np.ndarray]  # episode -> (K,) bool
    mode: str = "task"
    """`task` (named from each task's text), `named` (--objects a,b) or `all` (no task conditioning: every
    simulator object, or with SAM masks every object SAM proposes on the first frame)."""
    per_task: dict[str, list[str]] | None = None
    """Mode `task`: task text -> the entities named from it, as the extractor gave them."""


def make_extractor(cfg: PrecomputeConfig):
    """The entity extractor the settings name: the built-in rules, or an LLM asked the paper's question."""
    if not cfg.entity_model:
        return extract_entities
    return LLMEntityExtractor.from_pretrained(cfg.entity_model, device=cfg.device, trust_remote_code=cfg.trust_remote_code)


class Pipeline:
    """The models, loaded once, and the encoder built on them."""

    def __init__(self, cfg: PrecomputeConfig, plan: EntityPlan, replay: Replay | None = None,
                 read_objects: tuple[bool, ...] | None = None):
        """replay: the recording's simulator, needed for simulator masks (`cfg.masks == "simulator"`);
        read_objects: the object slots whose features are computed (`SlotTreeEncoder`; None: all)."""
        torch.manual_seed(cfg.seed)
        self.timer = StageTimer()
        self.models: dict[str, dict] = {}
        with self.timer("load_models"):
            self.backbone = load_backbone(cfg.backbone, cfg.device, cfg.input_size, seed=cfg.seed, precision=cfg.precision)
            self.models["backbone"] = self.backbone.provenance.as_dict()
            if cfg.masks == "simulator":
                self.models["masks"] = replay.provenance
                self.source = SimulatorSource(replay.masks(plan.entities), timer=self.timer)
            else:
                self.source = self._sam_source(cfg, plan)
        self.encoder = SlotTreeEncoder(
            self.backbone, self.source, len(plan.entities), cfg.parts, cfg.mask_size, cfg.store_dense, timer=self.timer,
            slot_features=cfg.slot_features, crop_size=cfg.crop_size, read_objects=read_objects,
        )

    def _sam_source(self, cfg: PrecomputeConfig, plan: EntityPlan) -> SamTrackSource:
        sam, provenance = load_sam(cfg.sam, cfg.device, seed=cfg.seed + 1)
        self.models["sam"] = provenance.as_dict()
        detector = None
        propose = plan.mode == "all"  # SAM's first-frame proposals fill the slots
        if not propose and (cfg.boxes_file is None or cfg.redetect_every):
            detector = load_detector(cfg.detector, cfg.device, cfg.box_threshold, seed=cfg.seed + 2)
            # The threshold applied, which with box_threshold None is the detector's own default.
            self.models["detector"] = {**detector.provenance.as_dict(), "box_threshold": detector.box_threshold}
        tracker, provenance = build_tracker(
            cfg.tracker, cfg.device, propagation=cfg.propagation, sam2_model=cfg.sam2_model, precision=cfg.precision,
            seed=cfg.seed + 3,
        )
        if provenance is not None:
            self.models["tracker"] = provenance.as_dict()
        return SamTrackSource(
            FrameSegmenter(sam, cfg.auto_masks, cfg.precision), tracker, plan.entities, detector,
            propose=propose, redetect_every=cfg.redetect_every, proposal_inside=cfg.parts.inside, timer=self.timer,
        )
