"""Masked-crop slot features: a slot's feature comes from its own pixels alone; pooled features see context."""

import numpy as np
import pytest
import torch

from hodor_pre.backbone import load_backbone
from hodor_pre.precompute_config import PrecomputeConfig
from hodor_pre.crops import crop_transforms, masked_crop_features
from hodor_pre.pooling import pool_masks
from hodor_schemas import HodorError


@pytest.fixture(scope="module")
def backbone():
    return load_backbone("tiny-random", "cpu", (56, 56), seed=0)


def _frame_and_masks(size=64):
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
    masks = torch.zeros((3, size, size), dtype=torch.bool)
    masks[0, 10:30, 20:28] = True  # a tall box: its crop is widened to a square
    masks[1, 40:44, 40:60] = True
    # masks[2] stays empty
    return frame, masks


def test_crop_feature_ignores_pixels_outside_its_mask_and_pooled_does_not(backbone):
    frame, masks = _frame_and_masks()
    changed = np.where(masks[:2].any(0).numpy()[..., None], frame, 255 - frame).astype(np.uint8)  # only outside pixels
    crop, nonempty = masked_crop_features(backbone, frame, masks)
    crop_changed, _ = masked_crop_features(backbone, changed, masks)
    assert crop.shape == (3, backbone.slot_dim) and nonempty.tolist() == [True, True, False]
    torch.testing.assert_close(crop, crop_changed, rtol=0, atol=0)
    assert not crop[2].any()
    pooled, _ = pool_masks(backbone(frame[None]).patches[0], masks)
    pooled_changed, _ = pool_masks(backbone(changed[None]).patches[0], masks)
    assert (pooled[:2] - pooled_changed[:2]).norm(dim=1).min() > 1e-3 * pooled[:2].norm(dim=1).max()


def test_crop_feature_follows_the_pixels_inside_its_mask(backbone):
    frame, masks = _frame_and_masks()
    changed = np.where(masks[0].numpy()[..., None], 255 - frame, frame).astype(np.uint8)
    before, _ = masked_crop_features(backbone, frame, masks)
    after, _ = masked_crop_features(backbone, changed, masks)
    assert (before[0] - after[0]).norm() > 0 and torch.equal(before[1], after[1])


def test_crop_window_holds_the_box_at_the_inputs_aspect():
    masks = torch.zeros((1, 40, 80), dtype=torch.bool)
    masks[0, 10:20, 20:60] = True  # 40 px wide, 10 high, on a 80 x 40 frame
    (theta,) = crop_transforms(masks, (32, 32))  # a square input: a 40 x 40 window
    corners = theta @ torch.tensor([[-1.0, -1.0, 1.0], [1.0, 1.0, 1.0]]).T  # frame coordinates in [-1, 1]
    left, right = (corners[0] + 1) / 2 * 80
    top, bottom = (corners[1] + 1) / 2 * 40
    assert torch.allclose(torch.stack([left, right, top, bottom]), torch.tensor([20.0, 60.0, -5.0, 35.0]))


def test_slot_features_setting_is_checked():
    assert PrecomputeConfig().slot_features == "pooled"
    with pytest.raises(HodorError, match="masked-crop"):
        PrecomputeConfig(slot_features="crop")


def test_the_setting_recorded_in_a_cache_reaches_the_online_encoders_pipeline():
    from hodor_pre.precompute_config import resolve_config
    from hodor_pre.pipeline import EntityPlan, Pipeline

    recorded = resolve_config("tiny-random", {"slot_features": "masked-crop"}).to_dict()  # as EncoderRecord.config holds it
    pipeline = Pipeline(PrecomputeConfig.from_dict(recorded), EntityPlan(["red block"], {}))  # as OnlineEncoder builds it
    assert pipeline.encoder.slot_features == "masked-crop"
    assert PrecomputeConfig.from_dict({k: v for k, v in recorded.items() if k != "slot_features"}).slot_features == "pooled"


def test_crop_size_sets_what_the_backbone_sees_of_each_crop(backbone, monkeypatch):
    frame, masks = _frame_and_masks()
    seen = []
    encode = backbone.encode
    monkeypatch.setattr(backbone, "encode", lambda x: seen.append(tuple(x.shape)) or encode(x))
    small, _ = masked_crop_features(backbone, frame, masks, (28, 28))
    full, _ = masked_crop_features(backbone, frame, masks)
    assert seen == [(2, 3, 28, 28), (2, 3, 56, 56)]  # the two nonempty masks, at the crop size, then the input size
    assert small.shape == full.shape and not torch.equal(small, full)


def test_crop_size_round_trips_and_is_checked():
    cfg = PrecomputeConfig(slot_features="masked-crop", crop_size=(112, 112))
    assert PrecomputeConfig.from_dict(cfg.to_dict()).crop_size == (112, 112)
    assert PrecomputeConfig.from_dict(PrecomputeConfig().to_dict()).crop_size is None
    with pytest.raises(HodorError, match="`crop_size` 0 must be positive"):
        PrecomputeConfig(crop_size=(0, 0))
