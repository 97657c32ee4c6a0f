"""Mask tracking by label propagation over backbone patch features, carried to pixels by colour (no extra weights).

Each patch of a new frame takes the labels of its most similar patches in the first frame and the last few
(DINO's video segmentation), carried to pixels by colour; an object not found on a frame is invalid there. The
method, its departures from DINO and why: docs/methods/tracking.md.
"""

from __future__ import annotations

from collections import deque

import torch
import torch.nn.functional as F

from .source_types import FrameInput
from .stage_configs import TrackerConfig




def _window(gh: int, gw: int, radius: int) -> torch.Tensor:
    """(N, N) bool, N = gh * gw: whether two patches are within `radius` patches of each other."""
    ys, xs = torch.meshgrid(torch.arange(gh), torch.arange(gw), indexing="ij")
    ys, xs = ys.flatten(), xs.flatten()  # (N,)
    return ((ys[:, None] - ys[None]).abs() <= radius) & ((xs[:, None] - xs[None]).abs() <= radius)


class LabelPropagationTracker:
    """Carries K object masks through an episode, one frame at a time.

    `reset(frame, masks, valid)` on the first frame, then `step(frame)` per frame (the `Tracker` interface).
    A frame gives its patch features `frame.patches` (gh, gw, D) and its pixels `frame.image` (H, W, 3)
    uint8; masks are at image resolution (K, H, W), which need not be a multiple of the patch grid: labels
    live on a fine grid of whole cells per patch, (gh * ch, gw * cw) with ch = ceil(H / gh), resampled to and
    from the image. Masks are torch tensors; outputs live on the features' device.
    """

    def __init__(self, config: TrackerConfig | None = None):
        self.config = config or TrackerConfig()

    def fork(self) -> "LabelPropagationTracker":
        return LabelPropagationTracker(self.config)

    def reset(self, frame: FrameInput, masks: torch.Tensor, valid: torch.Tensor) -> None:
        """Start an episode: the first frame, its masks (K, H, W) bool and valid (K,) bool."""
        if masks.ndim != 3 or valid.shape != masks.shape[:1]:
            shapes = f"{tuple(masks.shape)}, {tuple(valid.shape)}"
            raise ValueError(f"expected masks (K, H, W) and valid (K,), got {shapes}")
        features = frame.patches  # (gh, gw, D)
        self.device = features.device
        self.grid = tuple(features.shape[:2])  # (gh, gw)
        self.image_size = tuple(masks.shape[1:])  # (H, W)
        self.cell = tuple(-(-size // cells) for size, cells in zip(self.image_size, self.grid))  # (ch, cw)
        self.fine = (self.grid[0] * self.cell[0], self.grid[1] * self.cell[1])
        self.outside = ~_window(*self.grid, self.config.radius).to(self.device)  # (N, N)
        steps = [round(self.config.shift * c) for c in self.cell]  # (sy, sx) fine pixels
        self.offsets = [(dy, dx) for dy in sorted({-steps[0], 0, steps[0]}) for dx in sorted({-steps[1], 0, steps[1]})]
        offset_weight = [1.0 if offset == (0, 0) else self.config.shift_weight for offset in self.offsets]
        self.offset_weight = torch.tensor(offset_weight, device=self.device)  # (O,)
        self.pad = max(steps)  # fine pixels around each frame's labels, for reads beyond the border
        self.frame_pixels = (self.fine[0] + 2 * self.pad) * (self.fine[1] + 2 * self.pad)  # Hp * Wp
        self.source_pixel = self._source_pixels()  # (N, P, O)
        labels = self._fine_labels(masks, valid)  # (K + 1, Fh, Fw)
        self.first = self._memory(frame, labels)
        self.recent: deque[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = deque(maxlen=self.config.n_last_frames)
        self._set_reference(labels, valid)

    def correct(self, masks: torch.Tensor, valid: torch.Tensor) -> None:
        """Replace the latest frame's labels with masks from re-detection: (K, H, W) bool, (K,) bool.

        An object valid here is tracked (again) from this mask, with its area as the new reference; an
        object invalid here is dropped for good. To keep a track the detector missed, pass its current mask.

        The corrected frame becomes the context's anchor in place of the first frame, and older frames are
        forgotten: their labels contradict the correction wherever it differs from the track (a revived
        object is background in every frame it was lost in) and would outvote it.
        """
        if tuple(masks.shape) != (len(self.valid), *self.image_size) or valid.shape != self.valid.shape:
            expected = (len(self.valid), *self.image_size)
            raise ValueError(f"expected masks {expected} and valid {expected[:1]}, got {tuple(masks.shape)}")
        labels = self._fine_labels(masks, valid)  # (K + 1, Fh, Fw)
        keys, colours, _ = self.recent[-1] if self.recent else self.first
        self.first = (keys, colours, self._padded(labels))
        self.recent.clear()
        self._set_reference(labels, valid)

    def step(self, frame: FrameInput) -> tuple[torch.Tensor, torch.Tensor]:
        """Propagate the labels to a new frame: masks (K, H, W) bool and valid (K,) bool."""
        if tuple(frame.patches.shape[:2]) != self.grid:
            raise ValueError(f"expected a {self.grid} patch grid, got {tuple(frame.patches.shape[:2])}")
        cfg = self.config
        context = [self.first, *self.recent]
        query = self._flatten(frame.patches)  # (N, D)
        keys = torch.cat([k for k, _, _ in context])  # (C * N, D)
        similarity = query @ keys.T  # (N, C * N)
        n = len(query)
        similarity.view(n, len(context), n).masked_fill_(self.outside[:, None], float("-inf"))
        # The anchor is always consulted: a top-k of its own beside the recent frames' (DINO takes one top-k
        # over all frames, where recent frames that agree on a wrong label crowd the anchor out and keep it).
        top, index = similarity[:, :n].topk(min(cfg.topk, n), dim=1)  # (N, k)
        anchor = top.shape[1]
        if self.recent:
            top_recent, index_recent = similarity[:, n:].topk(min(cfg.topk, similarity.shape[1] - n), dim=1)
            top, index = torch.cat([top, top_recent], 1), torch.cat([index, index_recent + n], 1)  # (N, k')
        # Cells outside the window weigh exp(-inf) = 0; a patch's own cell is always inside.
        weights = torch.softmax(top / cfg.temperature, dim=1)  # (N, k')
        weights[:, :anchor] *= cfg.anchor_weight

        image = self._fine_image(frame.image)  # (3, Fh, Fw)
        colours = self._tiles(image)  # (N, P, 3), P = ch * cw pixels per patch
        # Each source pixel is read at every offset (O of them) within the matched patch and its surroundings.
        source_colours = torch.cat([c for _, c, _ in context], dim=1)[:, index]  # (O, N, k, P, 3)
        distance2 = (source_colours - colours[None, :, None]).square().sum(-1)  # (O, N, k, P)
        agreement = torch.exp(-distance2 / (2 * cfg.colour_sigma**2))
        votes = self.offset_weight[:, None, None, None] * weights[None, ..., None] * agreement  # (O, N, k, P)
        # Each pixel keeps its `pixel_topk` best sources: a handful that agree must outvote the many that
        # merely resemble it (an object's few pixels against a background of a similar colour).
        votes = votes.permute(1, 3, 0, 2).flatten(2)  # (N, P, O * k)
        votes, best = votes.topk(min(cfg.pixel_topk, votes.shape[2]), dim=2)  # (N, P, m)
        # Labels are read for the kept sources only (reading all O * k' of them, as for colours, took a fifth
        # of a step): source = offset * k' + match, the match a frame c and a patch j (index = c * N + j), read
        # in frame c's padded labels at row source_pixel[j, p, offset].
        match = index.gather(1, (best % index.shape[1]).flatten(1)).view(best.shape)  # (N, P, m)
        pixel = torch.arange(best.shape[1], device=self.device)[:, None]  # (P, 1)
        read = (match // n) * self.frame_pixels + self.source_pixel[match % n, pixel, best // index.shape[1]]  # (N, P, m)
        source_labels = torch.cat([lab for _, _, lab in context])[read]  # (N, P, m, K + 1)
        probs = torch.einsum("npm,npmc->npc", votes, source_labels)  # (N, P, K + 1)
        probs[..., 0] += cfg.unmatched_weight
        probs = probs / (votes.sum(2) + cfg.unmatched_weight).clamp(min=1e-12)[..., None]
        probs = self._untile(probs)  # (K + 1, Fh, Fw); an untracked object has no labels to carry

        winner = probs.argmax(0)  # (Fh, Fw)
        fine_masks = winner[None] == torch.arange(1, probs.shape[0], device=self.device)[:, None, None]  # (K, Fh, Fw)
        area = fine_masks.flatten(1).sum(1)  # (K,)
        confidence = (probs[1:] * fine_masks).flatten(1).sum(1) / area.clamp(min=1)  # (K,)
        shown = probs[1:].flatten(1).sum(1) >= cfg.min_area_ratio * self.reference_area  # (K,)
        self.valid = self.tracked & shown & (confidence >= cfg.min_confidence)
        masks = F.interpolate(fine_masks[None].float(), size=self.image_size, mode="nearest")[0] > 0.5  # (K, H, W)
        masks &= self.valid[:, None, None]
        self.recent.append((query, self._shifted_tiles(image), self._padded(probs)))
        return masks, self.valid.clone()

    # -- helpers -----------------------------------------------------------------------------------------

    def _memory(self, frame: FrameInput, labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """A context entry: keys (N, D), colour tiles (O, N, P, 3) and padded labels (Hp * Wp, K + 1)."""
        return self._flatten(frame.patches), self._shifted_tiles(self._fine_image(frame.image)), self._padded(labels)

    @staticmethod
    def _flatten(features: torch.Tensor) -> torch.Tensor:
        """(gh, gw, D) -> (N, D), L2-normalised so that dot products are cosine similarities."""
        return F.normalize(features.float().flatten(0, 1), dim=1)

    def _tiles(self, x: torch.Tensor) -> torch.Tensor:
        """(C, Fh, Fw) -> (N, P, C): each patch's cell of pixels, row by row."""
        (gh, gw), (ch, cw) = self.grid, self.cell
        return x.reshape(-1, gh, ch, gw, cw).permute(1, 3, 2, 4, 0).reshape(gh * gw, ch * cw, -1)

    def _shifted_tiles(self, x: torch.Tensor) -> torch.Tensor:
        """(C, Fh, Fw) -> (O, N, P, C): the tiles of x read at each offset (dy, dx), tile pixel (y, x) holding
        x[y + dy, x + dx]; beyond the border, the nearest border pixel. Colours are kept this way, every
        source's tile one contiguous read; labels, read for a few sources per pixel, as `_padded`."""
        padded, pad, (fh, fw) = self._pad(x), self.pad, self.fine
        return torch.stack([self._tiles(padded[:, pad + dy : pad + dy + fh, pad + dx : pad + dx + fw]) for dy, dx in self.offsets])

    def _pad(self, x: torch.Tensor) -> torch.Tensor:
        """(C, Fh, Fw) -> (C, Hp, Wp): `pad` more pixels on each side, the nearest border pixel's."""
        return F.pad(x[None], (self.pad,) * 4, mode="replicate")[0] if self.pad else x

    def _padded(self, x: torch.Tensor) -> torch.Tensor:
        """(C, Fh, Fw) -> (Hp * Wp, C): `_pad`, one row per pixel (what `source_pixel` indexes)."""
        return self._pad(x).flatten(1).T.contiguous()

    def _source_pixels(self) -> torch.Tensor:
        """(N, P, O) long: for patch j, tile pixel p (row by row) and offset (dy, dx), the row in `_padded` of
        fine pixel (y + dy, x + dx), (y, x) the tile pixel's place."""
        fh, fw = self.fine
        ys, xs = torch.meshgrid(torch.arange(fh), torch.arange(fw), indexing="ij")
        place = self._tiles(torch.stack([ys, xs]))  # (N, P, 2)
        pixel = place[:, :, None] + torch.tensor(self.offsets) + self.pad  # (N, P, O, 2)
        return (pixel[..., 0] * (fw + 2 * self.pad) + pixel[..., 1]).to(self.device)

    def _untile(self, tiles: torch.Tensor) -> torch.Tensor:
        """(N, P, C) -> (C, Fh, Fw), the inverse of `_tiles`."""
        (gh, gw), (ch, cw) = self.grid, self.cell
        return tiles.reshape(gh, gw, ch, cw, -1).permute(4, 0, 2, 1, 3).reshape(-1, *self.fine)

    def _fine_image(self, image) -> torch.Tensor:
        """(H, W, 3) uint8 -> (3, Fh, Fw) float in [0, 1] on the fine grid."""
        pixels = torch.as_tensor(image, device=self.device).permute(2, 0, 1)[None].float() / 255.0  # (1, 3, H, W)
        if tuple(pixels.shape[2:]) != self.image_size:
            raise ValueError(f"expected a {self.image_size} image, got {tuple(pixels.shape[2:])}")
        if self.fine == self.image_size:
            return pixels[0]
        return F.interpolate(pixels, size=self.fine, mode="bilinear", align_corners=False, antialias=True)[0]

    def _fine_labels(self, masks: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Soft labels on the fine grid, (K + 1, Fh, Fw): background, then each object's area fraction."""
        objects = masks.to(self.device).float() * valid.to(self.device)[:, None, None].float()  # (K, H, W)
        if self.fine != self.image_size:
            objects = F.interpolate(objects[None], size=self.fine, mode="bilinear", align_corners=False)[0]
        objects = objects / objects.sum(0, keepdim=True).clamp(min=1.0)  # overlapping masks share a pixel
        return torch.cat([1.0 - objects.sum(0, keepdim=True), objects])  # (K + 1, Fh, Fw)

    def _set_reference(self, labels: torch.Tensor, valid: torch.Tensor) -> None:
        """Tracked objects and reference soft areas (in fine pixels) from fine labels (K + 1, Fh, Fw)."""
        self.tracked = valid.to(self.device, torch.bool).clone()  # (K,): may be valid on a frame
        self.valid = self.tracked.clone()  # (K,): valid on the latest frame
        self.reference_area = labels[1:].flatten(1).sum(1)  # (K,)


def mask_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU of masks (K, H, W) and (M, H, W) -> (K, M); 0 where both are empty."""
    a, b = a.flatten(1).float(), b.flatten(1).float()
    inter = a @ b.T  # (K, M)
    union = a.sum(1)[:, None] + b.sum(1)[None] - inter
    return inter / union.clamp(min=1)
