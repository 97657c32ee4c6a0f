"""Where object masks come from in the paper's pipeline: found on the first frame, then tracked.

First frame, one of three ways:
- detected: the open-vocabulary detector finds each active entity, its box prompts SAM for the mask;
- annotated: hand-given first-frame boxes prompt SAM (the paper's simulated setting, `--boxes`);
- proposed (`--objects all`, no task conditioning): SAM's automatic masks, largest first, each kept only
  if at most `inside` of it lies within objects already kept (so a part does not become an object), up
  to K.
Later frames: the tracker (trackers.py: label propagation over the backbone's patch features, or SAM 2); with
`redetect_every = k`, the detector runs again every k frames and a detection replaces the entity's tracked mask
(the paper's suggested robustification against drift), handed to the tracker as a correction. A lost object is
an invalid slot.
"""

from __future__ import annotations

import numpy as np
import torch

from .detection import Detector
from .source_types import EpisodeStart, FrameInput, StageTimer
from .segmentation import FrameEmbeddings, FrameSegmenter
from .trackers import Tracker


def largest_disjoint(candidates: torch.Tensor, k: int, inside: float) -> torch.Tensor:
    """Indices of up to k candidate masks (N, H, W), largest first, skipping any candidate more than
    `inside` of whose area lies within the union of those already taken."""
    order = torch.argsort(candidates.flatten(1).sum(1), descending=True, stable=True)
    taken: list[int] = []
    union = torch.zeros(candidates.shape[1:], dtype=torch.bool)
    for n in order.tolist():
        if len(taken) == k:
            break
        mask = candidates[n]
        area = int(mask.sum())
        if area and int((mask & union).sum()) <= inside * area:
            taken.append(n)
            union |= mask
    return torch.tensor(taken, dtype=torch.long)


class SamTrackSource:
    """Object masks from detection (or boxes, or proposals) + SAM on the first frame, then tracking."""

    def __init__(
        self,
        segmenter: FrameSegmenter,
        tracker: Tracker,
        entities: list[str],
        detector: Detector | None,
        propose: bool = False,
        redetect_every: int = 0,
        proposal_inside: float = 0.5,
        timer: StageTimer | None = None,
    ):
        if not propose and detector is None and redetect_every:
            raise ValueError("re-detection needs a detector")
        self.segmenter = segmenter
        self.tracker = tracker
        self.entities = entities
        self.detector = detector
        self.propose = propose
        self.redetect_every = redetect_every
        self.proposal_inside = proposal_inside
        self.timer = timer or StageTimer()
        self.missing: list[str] = []
        """Entities the last episode's first frame did not show (reported as warnings)."""
        self._embeddings: FrameEmbeddings | None = None
        self._batch_index = 0
        self._auto: torch.Tensor | None = None
        self._t = 0

    # -- ObjectSource ---------------------------------------------------------------------------------
    def fork(self) -> "SamTrackSource":
        # The segmenter's selected embedding is set again at every frame's start, so episodes in lockstep (whose
        # frames are encoded one after the other) can share it; the tracks are the fork's own.
        return SamTrackSource(self.segmenter, self.tracker.fork(), self.entities, self.detector, self.propose,
                              self.redetect_every, self.proposal_inside, self.timer)

    def prepare(self, frames: np.ndarray) -> None:
        with self.timer("sam_encoder"):
            self._embeddings = self.segmenter.embed(frames)
        self._batch_index = 0

    def start(self, frame: FrameInput, episode: EpisodeStart):
        self._next_frame()
        self._t = 0
        k = len(self.entities)
        if self.propose:
            with self.timer("sam_auto"):
                candidates, _ = self.segmenter.automatic_masks()  # the whole frame's grid: no objects to sample in yet
            if not self.segmenter.auto.points_per_object:
                self._auto = candidates  # the whole frame's masks are this frame's part candidates too
            chosen = largest_disjoint(candidates, k, self.proposal_inside)
            masks = torch.zeros((k, *candidates.shape[1:]), dtype=torch.bool)
            masks[: len(chosen)] = candidates[chosen]
            valid = torch.zeros(k, dtype=torch.bool)
            valid[: len(chosen)] = True
        else:
            boxes = episode.boxes if episode.boxes is not None else self._detect(frame.image, episode.active)
            masks, valid = self._segment_boxes(boxes, episode.active)
        self.missing = [name for name, a, v in zip(self.entities, episode.active, valid.tolist()) if a and not v]
        self._active = torch.as_tensor(episode.active, dtype=torch.bool)
        with self.timer("track"):
            self.tracker.reset(frame, masks, valid)
        return masks, valid

    def follow(self, frame: FrameInput):
        self._next_frame()
        self._t += 1
        with self.timer("track"):
            masks, valid = self.tracker.step(frame)
        if self.redetect_every and self._t % self.redetect_every == 0:
            det_masks, det_valid = self._segment_boxes(self._detect(frame.image, self._active.numpy()), self._active.numpy())
            masks = torch.where(det_valid[:, None, None], det_masks, masks)
            valid = valid | det_valid
            with self.timer("track"):
                self.tracker.correct(masks, valid)
        return masks, valid

    def part_candidates(self, frame: FrameInput, object_masks: torch.Tensor, object_valid: torch.Tensor) -> torch.Tensor:
        if self._auto is None:
            with self.timer("sam_auto"):
                self._auto, _ = self.segmenter.part_masks(object_masks, object_valid)
        return self._auto

    # -- helpers --------------------------------------------------------------------------------------
    def _next_frame(self) -> None:
        self.segmenter.select(self._embeddings, self._batch_index)
        self._batch_index += 1
        self._auto = None

    def _detect(self, image: np.ndarray, active: np.ndarray) -> np.ndarray:
        """(K, 4) pixel boxes of the active entities, NaN where not found or not active."""
        boxes = np.full((len(self.entities), 4), np.nan, np.float32)
        idx = np.flatnonzero(active)
        if len(idx):
            with self.timer("detect"):
                det = self.detector(image, [self.entities[i] for i in idx])
            boxes[idx[det.found]] = det.boxes[det.found]
        return boxes

    def _segment_boxes(self, boxes: np.ndarray, active: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        h, w = self.segmenter.frame_size
        masks = torch.zeros((len(self.entities), h, w), dtype=torch.bool)
        present = np.flatnonzero(np.asarray(active, bool) & ~np.isnan(boxes).any(1))
        if len(present):
            with self.timer("sam_boxes"):
                masks[present] = self.segmenter.box_masks(boxes[present])
        return masks, masks.flatten(1).any(1)
