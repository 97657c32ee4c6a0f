"""Mask pooling, box normalisation and the part-assignment rules, on cases small enough to check by hand."""

import pytest
import torch

from hodor_pre.parts import assign_parts
from hodor_pre.pooling import mask_weights, masks_to_boxes, pool_masks, resize_masks
from hodor_pre.stage_configs import PartRules


def test_pool_weights_patches_by_covered_area():
    # A 4x4 frame on a 2x2 grid: each patch is a 2x2 pixel block with a scalar feature.
    patches = torch.tensor([[[1.0], [2.0]], [[3.0], [4.0]]])  # (2, 2, 1)
    mask = torch.zeros(1, 4, 4, dtype=torch.bool)
    mask[0, 0:2, 0:2] = True  # all of patch (0, 0)
    mask[0, 0, 2] = True  # a quarter of patch (0, 1)
    w = mask_weights(mask, (2, 2))
    assert torch.allclose(w[0], torch.tensor([[1.0, 0.25], [0.0, 0.0]]))
    feat, nonempty = pool_masks(patches, mask)
    assert nonempty.tolist() == [True]
    assert feat[0, 0].item() == pytest.approx((1.0 * 1 + 2.0 * 0.25) / 1.25)


def test_pool_empty_mask_is_invalid_and_zero():
    patches = torch.randn(2, 2, 3)
    feat, nonempty = pool_masks(patches, torch.zeros(1, 4, 4, dtype=torch.bool))
    assert not nonempty[0] and torch.equal(feat[0], torch.zeros(3))


def test_pool_whole_frame_is_patch_mean():
    patches = torch.randn(3, 5, 8)
    feat, _ = pool_masks(patches, torch.ones(1, 30, 50, dtype=torch.bool))
    assert torch.allclose(feat[0], patches.mean((0, 1)), atol=1e-6)


def test_boxes_are_tight_and_normalised():
    masks = torch.zeros(3, 10, 20, dtype=torch.bool)
    masks[0, 2:5, 4:9] = True  # rows 2-4, cols 4-8
    masks[1, 0, 0] = True  # one pixel at the origin
    boxes = masks_to_boxes(masks)
    assert boxes[0].tolist() == pytest.approx([4 / 20, 2 / 10, 9 / 20, 5 / 10])
    assert boxes[1].tolist() == pytest.approx([0, 0, 1 / 20, 1 / 10])
    assert boxes[2].tolist() == [0, 0, 0, 0]  # empty


def test_resize_masks_nearest_keeps_blocks():
    m = torch.zeros(1, 4, 4, dtype=torch.bool)
    m[0, :2, :2] = True
    r = resize_masks(m, (8, 8))
    assert r[0, :4, :4].all() and not r[0, 4:, :].any() and not r[0, :, 4:].any()


def _box(h, w, y0, y1, x0, x1):
    m = torch.zeros(h, w, dtype=torch.bool)
    m[y0:y1, x0:x1] = True
    return m


def test_part_rules():
    h = w = 20
    objects = torch.stack([_box(h, w, 0, 10, 0, 10), _box(h, w, 0, 10, 10, 20)])  # left and right halves of the top
    valid = torch.tensor([True, True])
    cands = torch.stack([
        _box(h, w, 0, 4, 0, 4),  # 0: inside object 0 (area 16)
        _box(h, w, 0, 10, 0, 10),  # 1: object 0 itself (IoU 1): not a part
        _box(h, w, 0, 4, 7, 13),  # 2: 12 px in obj 0, 12 in obj 1 -> 0.5 in each, not more than 0.5: rejected
        _box(h, w, 0, 4, 8, 13),  # 3: 8 px in obj 0, 12 px in obj 1 -> object 1 holds more (0.6 > 0.5)
        _box(h, w, 12, 20, 0, 20),  # 4: below both objects: nobody's part
        _box(h, w, 5, 10, 0, 9),  # 5: inside object 0, area 45, larger than candidate 0
        _box(h, w, 2, 6, 2, 6),  # 6: inside object 0, area 16 (ties with 0; 0 comes first)
    ])
    slots = assign_parts(objects, valid, cands, PartRules(max_parts=2))
    # Object 0 keeps its two largest parts: 5 (45 px), then 0 (16 px, first of the tie with 6).
    assert slots.valid.tolist() == [True, True, True, False]
    assert slots.parent.tolist() == [0, 0, 1, -1]
    assert torch.equal(slots.masks[0], cands[5]) and torch.equal(slots.masks[1], cands[0])
    assert torch.equal(slots.masks[2], cands[3])
    assert not slots.masks[3].any()


def test_part_of_invalid_object_is_dropped():
    objects = torch.stack([_box(10, 10, 0, 5, 0, 5)])
    slots = assign_parts(objects, torch.tensor([False]), torch.stack([_box(10, 10, 0, 2, 0, 2)]), PartRules(max_parts=3))
    assert not slots.valid.any() and (slots.parent == -1).all()


def test_part_threshold_is_configurable():
    objects = torch.stack([_box(10, 10, 0, 5, 0, 10)])
    cand = torch.stack([_box(10, 10, 3, 7, 0, 10)])  # half inside (20 of 40 px)
    assert not assign_parts(objects, torch.tensor([True]), cand, PartRules(inside=0.5)).valid.any()
    assert assign_parts(objects, torch.tensor([True]), cand, PartRules(inside=0.4)).valid[0]
