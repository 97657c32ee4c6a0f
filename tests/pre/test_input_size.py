"""Non-square frames keep their aspect ratio: one side given, the short side of each camera's frames, the long side
rounded to the backbone's multiple; the patch grid, mask pooling, the cache's record and the online encoder agree."""

import numpy as np
import pytest
import torch

from hodor_pre.backbone import MobileNetV2Backbone, load_backbone, resolve_input_size
from hodor_pre.detection import load_detector
from hodor_pre.encoder import SlotTreeEncoder
from hodor_pre.models import Provenance
from hodor_pre.online import OnlineEncoder
from hodor_pre.pooling import pool_masks
from hodor_pre.precompute import _camera_spec
from hodor_pre.precompute_config import PrecomputeConfig, resolve_config
from hodor_pre.segmentation import FrameSegmenter, load_sam
from hodor_pre.source_types import EpisodeStart
from hodor_pre.sources import SamTrackSource
from hodor_pre.stage_configs import AutoMaskConfig, PartRules
from hodor_pre.tracking import LabelPropagationTracker
from hodor_schemas import CacheSpec, EncoderRecord
from hodor_testing.toy_dataset import draw_scene

CAM = "observation.images.top"


@pytest.mark.parametrize("size, frame, multiple, expected", [
    (224, (480, 640), 14, (224, 294)),  # 224 x 4/3 = 298.7, rounded to 21 patches of 14
    (224, (640, 480), 14, (294, 224)),  # portrait: the short side is the width
    (224, (224, 224), 14, (224, 224)),
    (448, (480, 640), 32, (448, 608)),  # MobileNetV2: 597.3 rounded to its stride 32
    ((112, 168), (480, 640), 14, (112, 168)),  # an exact (h, w) is kept
])
def test_one_side_is_the_short_side_and_the_long_side_keeps_the_aspect_ratio(size, frame, multiple, expected):
    assert resolve_input_size(size, frame, multiple) == expected


def test_the_command_line_size_is_one_side():
    assert resolve_config("paper", {"input_size": 224}).input_size == 224
    assert PrecomputeConfig.from_dict(resolve_config("paper", {}).to_dict()).input_size == 224
    assert PrecomputeConfig.from_dict({"input_size": [224, 224]}).input_size == (224, 224)  # an older cache's


def test_tiny_dinov2_sees_non_square_frames_at_their_aspect_ratio():
    bb = load_backbone("tiny-random", "cpu", 28, seed=0)
    frames = np.random.default_rng(0).integers(0, 255, (2, 48, 96, 3), dtype=np.uint8)
    assert bb.input_size_for((48, 96)) == (28, 56) and bb.grid_for((48, 96)) == (2, 4)
    out = bb(frames)
    assert out.patches.shape == (2, 2, 4, bb.slot_dim)
    # Cell (0, 2) of the 2 x 4 grid is exactly frame rows 0-23, columns 48-71: pooling over that mask is that cell.
    mask = torch.zeros((1, 48, 96), dtype=torch.bool)
    mask[0, :24, 48:72] = True
    pooled, _ = pool_masks(out.patches[1], mask)
    assert torch.allclose(pooled[0], out.patches[1, 0, 2], atol=1e-6)


def test_mobilenet_v2_needs_no_multiple_of_14():
    import torchvision

    bb = MobileNetV2Backbone(torchvision.models.mobilenet_v2(), Provenance(id="random"), 64, "cpu")
    assert bb.input_size_for((48, 96)) == (64, 128)
    assert bb(np.zeros((1, 48, 96, 3), np.uint8)).patches.shape[1:3] == (4, 8)  # the stride-16 grid


def test_each_cameras_size_is_recorded_with_the_cache():
    bb = load_backbone("tiny-random", "cpu", 28, seed=0)
    wide, square = _camera_spec(bb, CAM, (48, 96), store_dense=True), _camera_spec(bb, "square", (48, 48), store_dense=False)
    assert wide.input_size == (28, 56) and wide.dense_grid == (2, 4) and square.input_size == (28, 28)
    spec = CacheSpec(episodes=(0,), lengths=(1,), entities=("cup",), max_parts=1, cameras=(wide, square), action_dim=1, state_dim=0)
    dims = spec.layout_attrs()["feature_dims"]
    assert dims[CAM]["input_size"] == [28, 56] and dims["square"]["input_size"] == [28, 28]


def test_the_online_encoder_sees_frames_at_the_cameras_recorded_size():
    config = resolve_config("tiny-random", {"input_size": 28, "objects": "cup"}).to_dict()
    record = EncoderRecord(
        config=config, models={}, entities=("cup",), cameras=(CAM,), max_parts=1, mask_size=(8, 8),
        feature_dims={CAM: {"scene": 32, "slot": 32, "image_size": [48, 96], "input_size": [28, 56]}}, objects_mode="named",
    )
    backbone = OnlineEncoder(record).pipeline.backbone
    # Frames of another size online still give the patch grid training saw.
    assert backbone.input_size_for((60, 60)) == (28, 56) and backbone.grid_for((60, 60)) == (2, 4)


def test_encoder_on_non_square_frames():
    backbone = load_backbone("tiny-random", "cpu", 28, seed=0)
    source = SamTrackSource(
        FrameSegmenter(load_sam("tiny-random", "cpu", seed=1)[0], AutoMaskConfig(points_per_side=4, pred_iou_thresh=0, stability_score_thresh=0)),
        LabelPropagationTracker(), ["red block"], load_detector("tiny-random", "cpu", box_threshold=0.0, seed=2),
    )
    encoder = SlotTreeEncoder(backbone, source, 1, PartRules(max_parts=2), (16, 32), store_dense=True)
    frames = np.stack([draw_scene(96, np.array([0.3 + 0.1 * t, 0.5]), np.array([0.7, 0.5]), (220, 40, 40), 1.0)[24:72] for t in range(3)])
    tree = encoder.encode_episode(frames, EpisodeStart(task="pick up the red block", active=np.array([True])))
    assert frames.shape[1:3] == (48, 96)
    assert tree.dense_feature.shape == (3, 2, 4, 32) and tree.object_mask.shape == (3, 1, 16, 32)
