"""Slots from masks: features averaged over a mask on the patch grid, and the tightest box around it."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def mask_weights(masks: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """Fraction of each patch cell that a mask covers.

    masks: (N, H, W) bool at frame resolution -> (N, gh, gw) float in [0, 1]. Area interpolation is
    exact when H, W are multiples of the grid and a box-filter approximation otherwise.
    """
    if masks.shape[0] == 0:
        return torch.zeros((0, *grid))
    return F.interpolate(masks[:, None].float(), size=grid, mode="area")[:, 0]


def pool_masks(patches: torch.Tensor, masks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Area-weighted average of patch features over each mask.

    patches: (gh, gw, D); masks: (N, H, W) bool -> features (N, D), nonempty (N,) bool. A patch counts
    with the fraction of its area that the mask covers, so a mask that covers half a cell gets half that
    cell's weight. Empty masks give zero features and nonempty False.
    """
    w = mask_weights(masks, patches.shape[:2]).flatten(1)  # (N, gh*gw)
    return _weighted_mean(w @ patches.flatten(0, 1), w.sum(1))


def pool_each(patches: torch.Tensor, weights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Weighted average of each image's own patch features: patches (N, gh, gw, D), weights (N, gh, gw) in
    [0, 1] -> features (N, D), nonempty (N,) bool (as `pool_masks`, one grid per mask)."""
    w = weights.flatten(1)  # (N, gh*gw)
    return _weighted_mean(torch.einsum("ng,ngd->nd", w, patches.flatten(1, 2)), w.sum(1))


def _weighted_mean(weighted_sum: torch.Tensor, total: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """weighted_sum (N, D), total weight (N,) -> means (N, D), zero where the weight is 0, and nonempty (N,)."""
    nonempty = total > 0
    return weighted_sum / total.clamp_min(1e-12)[:, None] * nonempty[:, None], nonempty


def masks_to_boxes(masks: torch.Tensor) -> torch.Tensor:
    """Tightest box around each mask, normalised: (N, H, W) bool -> (N, 4) x0, y0, x1, y1 in [0, 1].

    Pixel (i, j) covers [j, j+1) x [i, i+1), so a one-pixel mask at the origin has box (0, 0, 1/W, 1/H).
    Empty masks give an all-zero box.
    """
    n, h, w = masks.shape
    if n == 0:
        return torch.zeros((0, 4))
    cols, rows = masks.any(1), masks.any(2)  # (N, W), (N, H)
    xs = torch.arange(w, dtype=torch.float32)
    ys = torch.arange(h, dtype=torch.float32)
    big = float(max(h, w)) + 1
    x0 = torch.where(cols, xs, big).amin(1)
    x1 = torch.where(cols, xs + 1, -1.0).amax(1)
    y0 = torch.where(rows, ys, big).amin(1)
    y1 = torch.where(rows, ys + 1, -1.0).amax(1)
    boxes = torch.stack([x0 / w, y0 / h, x1 / w, y1 / h], dim=1)
    return boxes * cols.any(1, keepdim=True)


def resize_masks(masks: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Nearest-neighbour resize for storage: (N, H, W) bool -> (N, h, w) bool."""
    if masks.shape[0] == 0:
        return torch.zeros((0, *size), dtype=torch.bool)
    return F.interpolate(masks[:, None].float(), size=size, mode="nearest-exact")[:, 0] > 0.5
