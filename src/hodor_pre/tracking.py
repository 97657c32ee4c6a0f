"""Mask tracking by label propagation over backbone patch features (no extra weights).

The paper tracks the first-frame masks with XMem. The default here is the video-segmentation method of DINO
(Caron et al. 2021, `eval_video_segmentation.py`): each patch of a new frame takes the labels of its top-k
most similar patches, searched within a local window, in a context of the first frame (the anchor) and the
last few frames. It needs nothing but the patch features the slot pooling computes anyway.

Departures from DINO, and why:
- first-frame labels are area fractions on the patch grid, not nearest-neighbour one-hots, so small objects
  and mask borders are not lost to the downsampling;
- DINO's per-channel min-max renormalisation before the argmax is dropped: it inflates any faint label and
  would keep a vanished object alive;
- an object whose propagated label mass shrinks below `min_area_ratio` of its reference, or whose labels
  become diffuse (`min_confidence`), is *lost*: an invalid slot from then on, never a made-up mask, until
  `correct` (re-detection, the paper's suggested robustification) hands it back.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from hodor_schemas import HodorError

from .encoder import FrameInput


@dataclass
class TrackerConfig:
    """Label propagation settings (propagation defaults: DINO's DAVIS evaluation)."""

    topk: int = 5
    """Patches of the context a target patch takes its labels from."""
    radius: int = 12
    """Half-width, in patches, of the square window searched around a patch (DINO's
    size_mask_neighborhood)."""
    n_last_frames: int = 7
    """Recent frames in the context, besides the anchor (the first frame, or the last corrected one)."""
    temperature: float = 0.1
    """Softmax temperature on cosine similarities (DINO weights neighbours by exp(similarity / 0.1))."""
    min_area_ratio: float = 0.2
    """An object whose soft area (its label mass on the patch grid) falls below this fraction of its
    reference area (the first frame's, or the last correction's) is lost. Soft areas compare like with like:
    the argmax mask of a small object shrinks at patch resolution even when it is fully tracked."""
    min_confidence: float = 0.3
    """An object whose mean label probability over its own mask falls below this is lost: its label has
    spread thin over the frame instead of staying on one region."""

    def __post_init__(self):
        checks = (
            ("topk", self.topk >= 1, ">= 1"), ("radius", self.radius >= 0, ">= 0"),
            ("n_last_frames", self.n_last_frames >= 0, ">= 0"), ("temperature", self.temperature > 0, "> 0"),
            ("min_area_ratio", 0 <= self.min_area_ratio <= 1, "in [0, 1]"),
            ("min_confidence", 0 <= self.min_confidence <= 1, "in [0, 1]"),
        )
        for name, ok, rule in checks:
            if not ok:
                raise HodorError(f"tracker setting {name} must be {rule}, got {getattr(self, name)}")


def _window(gh: int, gw: int, radius: int) -> torch.Tensor:
    """(N, N) bool, N = gh * gw: whether two patches are within `radius` patches of each other."""
    ys, xs = torch.meshgrid(torch.arange(gh), torch.arange(gw), indexing="ij")
    ys, xs = ys.flatten(), xs.flatten()  # (N,)
    return ((ys[:, None] - ys[None]).abs() <= radius) & ((xs[:, None] - xs[None]).abs() <= radius)


class LabelPropagationTracker:
    """Carries K object masks through an episode, one frame at a time.

    `reset(frame, masks, valid)` on the first frame, then `step(frame)` per frame. Of a frame only its patch
    features `frame.patches` (gh, gw, D) are read; masks are at image resolution (K, H, W), which need not be
    a multiple of the patch grid. Masks are torch tensors; outputs live on the features' device.
    """

    def __init__(self, config: TrackerConfig | None = None):
        self.config = config or TrackerConfig()

    def reset(self, frame: FrameInput, masks: torch.Tensor, valid: torch.Tensor) -> None:
        """Start an episode: the first frame, its masks (K, H, W) bool and valid (K,) bool."""
        features = frame.patches  # (gh, gw, D)
        if masks.ndim != 3 or valid.shape != masks.shape[:1]:
            shapes = f"{tuple(masks.shape)}, {tuple(valid.shape)}"
            raise ValueError(f"expected masks (K, H, W) and valid (K,), got {shapes}")
        self.grid = tuple(features.shape[:2])  # (gh, gw)
        self.image_size = tuple(masks.shape[1:])  # (H, W)
        self.window = _window(*self.grid, self.config.radius).to(features.device)  # (N, N)
        labels = self._grid_labels(masks, valid)  # (N, K + 1)
        self.first = (self._flatten(features), labels)
        self.recent: deque[tuple[torch.Tensor, torch.Tensor]] = deque(maxlen=self.config.n_last_frames)
        self._set_reference(labels, valid)

    def correct(self, masks: torch.Tensor, valid: torch.Tensor) -> None:
        """Replace the latest frame's labels with masks from re-detection: (K, H, W) bool, (K,) bool.

        An object valid here is tracked (again) from this mask, with its area as the new reference; an
        object invalid here is lost. To keep a track the detector missed, pass its current mask.

        The corrected frame becomes the context's anchor in place of the first frame, and older frames are
        forgotten: their labels contradict the correction wherever it differs from the track (a revived
        object is background in every frame it was lost in) and would outvote it.
        """
        if tuple(masks.shape) != (len(self.valid), *self.image_size) or valid.shape != self.valid.shape:
            expected = (len(self.valid), *self.image_size)
            raise ValueError(f"expected masks {expected} and valid {expected[:1]}, got {tuple(masks.shape)}")
        labels = self._grid_labels(masks, valid)  # (N, K + 1)
        features = self.recent[-1][0] if self.recent else self.first[0]
        self.first = (features, labels)
        self.recent.clear()
        self._set_reference(labels, valid)

    def step(self, frame: FrameInput) -> tuple[torch.Tensor, torch.Tensor]:
        """Propagate the labels to a new frame: masks (K, H, W) bool and valid (K,) bool."""
        features = frame.patches  # (gh, gw, D)
        if tuple(features.shape[:2]) != self.grid:
            raise ValueError(f"expected a {self.grid} patch grid, got {tuple(features.shape[:2])}")
        cfg = self.config
        query = self._flatten(features)  # (N, D)
        context = [self.first, *self.recent]
        keys = torch.cat([f for f, _ in context])  # (C * N, D)
        labels = torch.cat([lab for _, lab in context])  # (C * N, K + 1)

        similarity = query @ keys.T  # (N, C * N)
        similarity = similarity.masked_fill(~self.window.repeat(1, len(context)), float("-inf"))
        top, index = similarity.topk(min(cfg.topk, similarity.shape[1]), dim=1)  # (N, k)
        # Cells outside the window weigh exp(-inf) = 0; a patch's own cell is always inside.
        weights = torch.softmax(top / cfg.temperature, dim=1)  # (N, k)
        probs = torch.einsum("nk,nkc->nc", weights, labels[index])  # (N, K + 1)

        probs = self._drop(probs, ~self.valid)
        masks, confidence = self._masks(probs)  # (K, H, W), (K,)
        shrunk = probs[:, 1:].sum(0) < cfg.min_area_ratio * self.reference_area  # (K,)
        lost = self.valid & (shrunk | (confidence < cfg.min_confidence))
        self.valid = self.valid & ~lost
        masks &= self.valid[:, None, None]
        self.recent.append((query, self._drop(probs, lost)))
        return masks, self.valid.clone()

    # -- helpers -----------------------------------------------------------------------------------------

    @staticmethod
    def _flatten(features: torch.Tensor) -> torch.Tensor:
        """(gh, gw, D) -> (N, D), L2-normalised so that dot products are cosine similarities."""
        return F.normalize(features.float().flatten(0, 1), dim=1)

    def _grid_labels(self, masks: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Soft labels on the patch grid, (N, K + 1): background, then each object's area fraction."""
        device = self.window.device
        objects = masks.to(device).float() * valid.to(device)[:, None, None].float()  # (K, H, W)
        objects = F.adaptive_avg_pool2d(objects[None], self.grid)[0]  # (K, gh, gw)
        covered = objects.sum(0, keepdim=True)  # (1, gh, gw)
        objects = objects / covered.clamp(min=1.0)  # overlapping masks share a patch
        labels = torch.cat([1.0 - objects.sum(0, keepdim=True), objects])  # (K + 1, gh, gw)
        return labels.flatten(1).T  # (N, K + 1)

    @staticmethod
    def _drop(probs: torch.Tensor, objects: torch.Tensor) -> torch.Tensor:
        """Hand the label mass of `objects` (K,) bool to the background: (N, K + 1) -> (N, K + 1)."""
        drop = torch.cat([torch.zeros(1, dtype=torch.bool, device=probs.device), objects])  # (K + 1,)
        probs = probs.clone()
        probs[:, 0] += probs[:, drop].sum(1)
        probs[:, drop] = 0.0
        return probs

    def _masks(self, probs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Image-resolution masks (K, H, W) bool and their mean label probabilities (K,) from (N, K + 1)."""
        grid = probs.T.reshape(1, -1, *self.grid)  # (1, K + 1, gh, gw)
        up = F.interpolate(grid, size=self.image_size, mode="bilinear", align_corners=False)
        up = up[0]  # (K + 1, H, W)
        winner = up.argmax(0)  # (H, W)
        objects = torch.arange(1, up.shape[0], device=up.device)[:, None, None]  # (K, 1, 1)
        masks = winner[None] == objects  # (K, H, W)
        area = masks.flatten(1).sum(1)  # (K,)
        confidence = (up[1:] * masks).flatten(1).sum(1) / area.clamp(min=1)  # (K,)
        return masks, confidence

    def _set_reference(self, labels: torch.Tensor, valid: torch.Tensor) -> None:
        """Validity and reference soft areas (in patches) from grid labels (N, K + 1)."""
        self.valid = valid.to(labels.device, torch.bool).clone()  # (K,)
        self.reference_area = labels[:, 1:].sum(0)  # (K,)


def mask_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU of masks (K, H, W) and (M, H, W) -> (K, M); 0 where both are empty."""
    a, b = a.flatten(1).float(), b.flatten(1).float()
    inter = a @ b.T  # (K, M)
    union = a.sum(1)[:, None] + b.sum(1)[None] - inter
    return inter / union.clamp(min=1)
