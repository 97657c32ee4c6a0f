"""Masked-crop slot features (`PrecomputeConfig.slot_features = "masked-crop"`): a departure from the paper.

The paper pools the whole frame's patch features over each mask. A convolutional backbone's receptive field
then carries the mask's surroundings into its slot: recolouring the rest of the kitchen moved the slide
cabinet's pooled MobileNetV2 feature by 63 % though none of its pixels changed, so every distractor reaches
every slot. Here each object and part is instead encoded on its own: the frame with every pixel outside the
mask set to the ImageNet mean (0 after normalisation), cut to the mask's box (widened to the backbone input's
aspect ratio, so nothing is stretched), resized to the backbone input, and its patch features averaged over
the mask as it lies in that crop. Masking happens at frame resolution, before any resampling, so the crop's
pixels depend on the mask's own pixels alone. The scene slot stays the whole frame's feature.

All crops of a frame go through the backbone in one call, so a frame costs one backbone pass per valid slot
on top of the whole-frame pass (the scene feature and the dense grid).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from .backbone import Backbone
from .pooling import masks_to_boxes, pool_each


def crop_transforms(masks: torch.Tensor, input_size: tuple[int, int]) -> torch.Tensor:
    """Affine maps (`F.affine_grid`'s theta) from a crop to the frame: masks (N, H, W) bool, all nonempty ->
    (N, 2, 3) float. Each crop is centred on its mask's tight box and is the smallest window of the input's
    aspect ratio that holds the box; the window may reach past the frame's edge (padded with the mean)."""
    h, w = masks.shape[1:]
    x0, y0, x1, y1 = masks_to_boxes(masks).T  # (N,) each, in [0, 1]
    aspect = input_size[1] / input_size[0]  # width / height of the crop
    crop_h = torch.maximum((y1 - y0) * h, (x1 - x0) * w / aspect)  # (N,) pixels
    theta = torch.zeros((len(masks), 2, 3))
    theta[:, 0, 0] = crop_h * aspect / w  # half the crop's width, in the frame's [-1, 1] coordinates
    theta[:, 1, 1] = crop_h / h
    theta[:, 0, 2] = x0 + x1 - 1  # the box's centre, in [-1, 1]
    theta[:, 1, 2] = y0 + y1 - 1
    return theta


@torch.no_grad()
def masked_crop_features(
    backbone: Backbone, frame: np.ndarray, masks: torch.Tensor, size: tuple[int, int] | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Each mask's feature from its own masked crop, seen by the backbone at `size` (default: the size the backbone
    sees the whole frame at):
    frame (H, W, 3) uint8, masks (N, H, W) bool -> features (N, D), nonempty (N,) bool; an empty mask gets a
    zero feature and no backbone pass."""
    size = tuple(size or backbone.input_size_for(frame.shape[:2]))
    nonempty = masks.flatten(1).any(1)  # (N,)
    feats = torch.zeros((len(masks), backbone.slot_dim))
    kept = masks[nonempty]  # (n, H, W)
    if len(kept) == 0:
        return feats, nonempty
    inside = kept[:, None].to(backbone.device, torch.float32)  # (n, 1, H, W)
    # Masked in the normalised space, where the ImageNet mean is 0: outside pixels become the mean colour.
    masked = backbone.normalise(backbone.to_unit(frame[None])) * inside  # (n, 3, H, W)
    theta = crop_transforms(kept, size).to(backbone.device)
    grid = F.affine_grid(theta, [len(kept), 1, *size], align_corners=False)  # (n, h, w, 2)
    crops = F.grid_sample(masked, grid, mode="bilinear", padding_mode="zeros", align_corners=False)  # (n, 3, h, w)
    coverage = F.grid_sample(inside, grid, mode="bilinear", padding_mode="zeros", align_corners=False)  # (n, 1, h, w)
    patches = backbone.encode(crops).patches  # (n, gh, gw, D)
    weights = F.interpolate(coverage, size=patches.shape[1:3], mode="area")[:, 0].cpu()  # (n, gh, gw)
    feats[nonempty], _ = pool_each(patches, weights)
    return feats, nonempty
