"""Mask tracking: label propagation on synthetic videos whose patch features are constructed.

Each pixel's feature is its object's identity embedding plus a texture (the background's fixed in the image,
an object's moving with it); patch features are their average over each patch plus noise, so boundary
patches mix identities as real backbone features do. The frame's pixels show the first three feature
channels, with pixel noise.
"""

from dataclasses import dataclass

import pytest
import torch
import torch.nn.functional as F

from hodor_pre.source_types import FrameInput
from hodor_pre.stage_configs import TrackerConfig
from hodor_pre.tracking import LabelPropagationTracker, mask_iou
from hodor_schemas import HodorError

GRID, DIM, NOISE = 16, 32, 0.3


@dataclass
class Shape:
    kind: str  # "square" (side = size) or "disc" (diameter = size)
    size: int
    start: tuple[float, float]  # (x, y) of the top-left corner of its bounding box on the first frame
    end: tuple[float, float]  # same on the last frame; linear in between
    hidden: range = range(0)  # frames where it is not drawn at all (occluded by background)


def _render(shape: Shape, t: int, n_frames: int, size: tuple[int, int]) -> tuple[torch.Tensor, int, int]:
    """(H, W) bool mask of `shape` at frame t, and its offset (dx, dy) from the first frame."""
    a = t / (n_frames - 1)
    x = round(shape.start[0] + a * (shape.end[0] - shape.start[0]))
    y = round(shape.start[1] + a * (shape.end[1] - shape.start[1]))
    ys, xs = torch.meshgrid(torch.arange(size[0]), torch.arange(size[1]), indexing="ij")
    if shape.kind == "square":
        mask = (xs >= x) & (xs < x + shape.size) & (ys >= y) & (ys < y + shape.size)
    else:
        r = shape.size / 2
        mask = (xs + 0.5 - x - r) ** 2 + (ys + 0.5 - y - r) ** 2 <= r * r
    if t in shape.hidden:
        mask = torch.zeros_like(mask)
    return mask, x - round(shape.start[0]), y - round(shape.start[1])


def _texture(gen: torch.Generator, size: tuple[int, int], cells: int) -> torch.Tensor:
    """(DIM, H, W) smooth random field."""
    coarse = torch.randn(1, DIM, cells, cells, generator=gen)
    return F.interpolate(coarse, size=size, mode="bilinear", align_corners=False)[0]


def make_video(shapes: list[Shape], n_frames: int = 30, size=(112, 112), seed: int = 0):
    """Frames (image (H, W, 3), patch features (GRID, GRID, DIM)) and true visible masks (K, H, W); later
    shapes on top. The image shows the first three feature channels."""
    gen = torch.Generator().manual_seed(seed)
    identity = torch.randn(len(shapes) + 1, DIM, generator=gen)  # (K + 1, DIM), background first
    background = _texture(gen, size, cells=8)
    textures = [_texture(gen, size, cells=4) for _ in shapes]
    features, truth = [], []
    for t in range(n_frames):
        ids = torch.zeros(size, dtype=torch.long)  # (H, W)
        pixel = background.clone()  # (DIM, H, W)
        for k, shape in enumerate(shapes, start=1):
            mask, dx, dy = _render(shape, t, n_frames, size)
            ids[mask] = k
            pixel = torch.where(mask, torch.roll(textures[k - 1], (dy, dx), dims=(1, 2)), pixel)
        pixel = pixel + identity[ids].permute(2, 0, 1)
        patches = F.adaptive_avg_pool2d(pixel[None], (GRID, GRID))[0].permute(1, 2, 0)  # (GRID, GRID, DIM)
        colour = (2 * pixel[:3].permute(1, 2, 0)).sigmoid() * 255 + 2 * torch.randn((*size, 3), generator=gen)
        image = colour.clamp(0, 255).to(torch.uint8).numpy()  # (H, W, 3)
        features.append(FrameInput(image=image, patches=patches + NOISE * torch.randn(patches.shape, generator=gen)))
        truth.append(ids[None] == torch.arange(1, len(shapes) + 1)[:, None, None])  # (K, H, W)
    return features, truth


def run_tracker(features, truth, config=None):
    """Track from the true first-frame masks; per later frame: masks (K, H, W) and valid (K,)."""
    torch.set_num_threads(1)
    tracker = LabelPropagationTracker(config)
    tracker.reset(features[0], truth[0], torch.ones(len(truth[0]), dtype=torch.bool))
    return tracker, [tracker.step(f) for f in features[1:]]


MOVING = [
    Shape("square", 20, start=(8, 76), end=(80, 70)),  # moves 3.6 widths right
    Shape("disc", 20, start=(84, 8), end=(12, 30)),  # moves 3.6 widths left and down
]


@pytest.mark.parametrize("size", [(112, 112), (100, 130)])  # a multiple of the patch grid, and not
def test_tracker_beats_copy_first_mask(size):
    features, truth = make_video(MOVING, size=size)
    width = 20 * size[1] / 112
    for k in range(len(MOVING)):
        ys0, xs0 = truth[0][k].nonzero().float().mean(0)
        ys1, xs1 = truth[-1][k].nonzero().float().mean(0)
        assert torch.hypot(ys1 - ys0, xs1 - xs0) > 2 * width  # farther than their own width, twice

    _, outputs = run_tracker(features, truth)
    tracked = torch.stack([mask_iou(m, gt).diag() for (m, _), gt in zip(outputs, truth[1:])])  # (T - 1, K)
    copied = torch.stack([mask_iou(truth[0], gt).diag() for gt in truth[1:]])  # (T - 1, K)
    print(f"\n{size}: mean IoU tracker {tracked.mean():.3f}, copy-first-mask {copied.mean():.3f}")
    assert all(valid.all() for _, valid in outputs)
    assert tracked.mean() >= copied.mean() + 0.3
    assert tracked.min() > 0.4  # no frame where a track drifts off its object


def _occlusion_video(occluder: str):
    disc = Shape("disc", 16, start=(52, 48), end=(52, 48))
    if occluder == "object":  # a larger square slides over the disc, covering it completely for a while
        return make_video([disc, Shape("square", 26, start=(5, 43), end=(92, 43))], seed=1)
    disc.hidden = range(10, 18)  # covered by something looking like the background
    return make_video([disc, Shape("square", 20, start=(8, 80), end=(80, 80))], seed=1)


def test_small_moving_object_is_kept():
    # A 5-pixel square, smaller than a 7-pixel patch, moves a pixel a frame across four cells, next to a larger
    # disc: on the patch grid it never fills a cell.
    small = [Shape("square", 5, start=(10, 60), end=(39, 50)), Shape("disc", 24, start=(70, 70), end=(70, 70))]
    features, truth = make_video(small, seed=3)
    _, outputs = run_tracker(features, truth)
    iou = torch.stack([mask_iou(m, gt).diag() for (m, _), gt in zip(outputs, truth[1:])])  # (T - 1, K)
    print(f"\nsmall square: mean IoU {iou[:, 0].mean():.3f}, min {iou[:, 0].min():.3f}")
    assert all(bool(v[0]) for _, v in outputs)
    assert iou[:, 0].mean() > 0.8 and iou[:, 0].min() > 0.6
    assert iou[:, 1].min() > 0.8


@pytest.mark.parametrize("occluder", ["object", "background"])
def test_occluded_object_becomes_invalid_and_comes_back(occluder):
    features, truth = _occlusion_video(occluder)
    _, outputs = run_tracker(features, truth)
    full_area = truth[0][0].sum()
    visible = [float(gt[0].sum() / full_area) for gt in truth[1:]]  # the disc's visible fraction per frame
    valid = [bool(v[0]) for _, v in outputs]
    disc_iou = [float(mask_iou(m[:1], gt[:1])) for (m, _), gt in zip(outputs, truth[1:])]
    covered = [t for t, f in enumerate(visible) if f == 0]
    shown = [t for t, f in enumerate(visible) if f == 1]

    assert covered and shown[-1] > covered[-1]  # (it is covered for a while, then shows again)
    assert not any(valid[t] for t in covered)  # no made-up mask while covered
    for masks, v in outputs:
        assert not masks[~v].any()  # an invalid slot has no mask
    assert all(valid[t] and disc_iou[t] > 0.7 for t in shown)  # tracked before, and again after
    partly = [t for t, f in enumerate(visible) if 0.2 < f < 0.8]
    assert partly or occluder == "background"  # (an object slides over it; the background hides it at once)
    assert all(disc_iou[t] > 0.5 for t in partly if valid[t])  # shrinks to what still shows
    square_iou = [float(mask_iou(m[1:], gt[1:])) for (m, _), gt in zip(outputs, truth[1:])]
    assert min(square_iou) > 0.45  # the other object is tracked throughout
    assert all(v[1] for _, v in outputs)


def test_object_comes_back_when_its_cells_look_less_like_the_anchor():
    # The disc is hidden (by something looking like the background) for longer than the recent frames reach
    # back, so when it shows again only the anchor labels it. Meanwhile something the pixels do not show has
    # changed the features of the cells around it, as an arm beside a knob changes a CNN's: extra channels,
    # zero on the first frame, make the disc's cells match the recent frames' (cosine 0.97) far better than
    # the anchor's (0.6), without changing which anchor cell matches best. The anchor's share of the vote
    # must still outweigh the background's, or the disc's pixels settle as background (anchor_weight 3: a
    # third of them, on every frame after it shows again).
    disc = Shape("disc", 16, start=(52, 48), end=(52, 48), hidden=range(10, 18))
    features, truth = make_video([disc, Shape("square", 20, start=(8, 80), end=(80, 80))], seed=3)
    gen = torch.Generator().manual_seed(53)
    scale = features[0].patches.norm(dim=-1).mean()
    context = torch.zeros(GRID, GRID, 8)
    context[4:12, 5:13] = 1.3 * scale * F.normalize(torch.randn(8, generator=gen), dim=0)  # the disc's cells, +- 2
    features = [FrameInput(image=f.image, patches=torch.cat([f.patches, min(t / 10, 1) * context], -1))
                for t, f in enumerate(features)]

    _, outputs = run_tracker(features, truth)
    back = range(18, 30)
    assert all(bool(outputs[t - 1][1][0]) for t in back)
    iou = [float(mask_iou(outputs[t - 1][0][:1], truth[t][:1])) for t in back]
    print(f"\ndisc after it shows again: IoU min {min(iou):.3f}")
    assert min(iou) > 0.9


def test_correct_hands_back_and_drops_objects():
    features, truth = _occlusion_video("background")  # the disc is hidden on frames 10-17
    torch.set_num_threads(1)
    tracker = LabelPropagationTracker()
    tracker.reset(features[0], truth[0], torch.tensor([False, True]))  # the disc was not detected at first
    for t in range(1, 5):
        masks, valid = tracker.step(features[t])
        assert valid.tolist() == [False, True] and not masks[0].any()
    tracker.correct(truth[4], torch.ones(2, dtype=torch.bool))  # re-detection found it on frame 4
    for t in range(5, 30):
        masks, valid = tracker.step(features[t])
        if t in range(10, 18):
            assert valid.tolist() == [False, True]
        else:  # tracked from the correction, and back from its anchor after the occlusion
            assert valid.all(), t
            assert mask_iou(masks, truth[t]).diag().min() > 0.5, t

    tracker.correct(masks, torch.tensor([True, False]))  # re-detection lost the square: dropped for good
    for t in (28, 29):
        masks, valid = tracker.step(features[t])
        assert valid.tolist() == [True, False] and not masks[1].any()


def test_outputs_shapes_dtype_determinism_and_initially_invalid_objects():
    features, truth = make_video(MOVING, n_frames=6, size=(100, 130))
    valid0 = torch.tensor([True, False])  # the disc was not detected on the first frame
    runs = []
    for _ in range(2):
        tracker = LabelPropagationTracker(TrackerConfig(n_last_frames=2))
        tracker.reset(features[0], truth[0], valid0)
        tracker.correct(truth[0], valid0)  # a correction before any step replaces the first frame's labels
        runs.append([tracker.step(f) for f in features[1:]])
    for (masks, valid), (masks2, valid2) in zip(*runs):
        assert masks.shape == (2, 100, 130) and masks.dtype == torch.bool
        assert valid.shape == (2,) and valid.dtype == torch.bool
        assert valid.tolist() == [True, False] and not masks[1].any()
        assert torch.equal(masks, masks2) and torch.equal(valid, valid2)
    assert len(tracker.recent) == 2

    with pytest.raises(ValueError, match="patch grid, got"):
        tracker.step(FrameInput(image=features[0].image, patches=features[0].patches[:8]))  # another patch grid
    with pytest.raises(ValueError, match=r"expected masks \(2, 100, 130\) and valid \(2,\), got \(2, 50, 130\)"):
        tracker.correct(truth[0][:, :50], valid0)  # another image size


@pytest.mark.parametrize(
    "field, value",
    [("topk", 0), ("radius", -1), ("n_last_frames", -1), ("temperature", 0.0), ("min_area_ratio", 1.5),
     ("min_confidence", -0.1)],
)
def test_config_validation(field, value):
    with pytest.raises(HodorError, match=field):
        TrackerConfig(**{field: value})
