"""Model adapters: tiny random models built through the same loaders as the real ones; the batched
automatic-mask path against segment-anything's own generator; detector output parsing with injected outputs."""

import numpy as np
import pytest
import torch

from hodor_pre.backbone import load_backbone
from hodor_pre.detection import best_boxes, load_detector
from hodor_pre.segmentation import AutoMaskConfig, FrameSegmenter, load_sam


@pytest.fixture(scope="module")
def tiny_sam():
    return load_sam("tiny-random", "cpu", seed=0)[0]


def _scene(size=64, seed=0):
    rng = np.random.default_rng(seed)
    img = np.full((size, size, 3), 90, np.uint8)
    img[8:30, 6:28] = (220, 40, 40)
    img[36:60, 30:62] = (40, 70, 220)
    return np.clip(img + rng.integers(0, 25, img.shape), 0, 255).astype(np.uint8)


class _PointPrompts(torch.nn.Module):
    """A prompt encoder that hands the point itself to the decoder (as its sparse embedding)."""

    def forward(self, points, boxes, masks):
        coords, _ = points  # (B, 1, 2) in the resized frame's pixels
        return coords.float(), torch.zeros((len(coords), 1, 1, 1))

    def get_dense_pe(self):
        return torch.zeros(1)


class _DiscDecoder(torch.nn.Module):
    """Three discs around each point, with predicted IoUs that vary over the frame: masks of several sizes and
    stabilities, some of them below each filter, and overlapping ones for the NMS to remove."""

    def __init__(self, low_res: int, scale: float):
        super().__init__()
        self.low_res, self.scale = low_res, scale  # low-res side; resized-frame pixels per low-res pixel

    def forward(self, image_embeddings, image_pe, sparse_prompt_embeddings, dense_prompt_embeddings, multimask_output):
        xy = sparse_prompt_embeddings[:, 0] / self.scale  # (B, 2) in low-res pixels
        grid = torch.arange(self.low_res, dtype=torch.float32)
        dist = torch.hypot(grid[None, None, :] - xy[:, 0, None, None], grid[None, :, None] - xy[:, 1, None, None])  # (B, h, w)
        radii = torch.tensor([4.0, 12.0, 30.0]) * self.low_res / 64
        logits = (radii[None, :, None, None] - dist[:, None]) * 0.5  # (B, 3, h, w)
        iou = 0.9 - 0.25 * torch.arange(3.0)[None] + 0.2 * torch.sin(xy[:, :1] / 7.0)  # (B, 3)
        return logits, iou


@pytest.mark.parametrize("thresholds", [(0.0, 0.0), (0.5, 0.8)])
def test_automatic_masks_equal_library(thresholds):
    from segment_anything import SamAutomaticMaskGenerator

    sam = load_sam("tiny-random", "cpu", seed=0)[0]
    # A random SAM proposes next to nothing, so both generators would agree on an empty answer: structured
    # prompts and masks make the filters, the batches and the NMS all do work.
    sam.prompt_encoder = _PointPrompts()
    sam.mask_decoder = _DiscDecoder(sam.image_encoder.img_size // 4, 4.0)
    img = _scene()
    per_side = 9  # 81 points: two batches of 64
    cfg = AutoMaskConfig(points_per_side=per_side, pred_iou_thresh=thresholds[0], stability_score_thresh=thresholds[1])
    assert per_side**2 > cfg.points_per_batch
    seg = FrameSegmenter(sam, cfg)
    seg.select(seg.embed(img[None]), 0)
    masks, _ = seg.automatic_masks()
    library = SamAutomaticMaskGenerator(
        sam, points_per_side=per_side, pred_iou_thresh=thresholds[0], stability_score_thresh=thresholds[1]
    ).generate(img)
    expected = np.stack([r["segmentation"] for r in library])
    unfiltered = SamAutomaticMaskGenerator(sam, points_per_side=per_side, pred_iou_thresh=0.0, stability_score_thresh=0.0,
                                           box_nms_thresh=1.0).generate(img)
    assert 3 <= len(library) < len(unfiltered)  # something is kept, and the filters or the NMS drop something
    assert masks.shape == expected.shape
    assert np.array_equal(masks.numpy(), expected)


def test_batched_embedding_equals_set_image(tiny_sam):
    frames = np.stack([_scene(seed=0), _scene(seed=1)])
    seg = FrameSegmenter(tiny_sam, AutoMaskConfig(points_per_side=4))
    emb = seg.embed(frames)
    seg.predictor.set_image(frames[1])
    assert torch.allclose(emb.features[1:2], seg.predictor.features, atol=1e-5)


def test_box_prompt_gives_one_mask_per_box(tiny_sam):
    seg = FrameSegmenter(tiny_sam, AutoMaskConfig(points_per_side=4))
    seg.select(seg.embed(_scene()[None]), 0)
    masks = seg.box_masks(np.array([[6, 8, 28, 30], [30, 36, 62, 60]], np.float32))
    assert masks.shape == (2, 64, 64) and masks.dtype == torch.bool


def test_tiny_backbone_shapes_and_batch_consistency():
    bb = load_backbone("tiny-random", "cpu", (56, 84), seed=0)
    frames = np.stack([_scene(seed=s) for s in range(3)])
    out = bb(frames)
    assert out.scene.shape == (3, bb.scene_dim) and out.patches.shape == (3, 4, 6, bb.slot_dim)
    single = bb(frames[2:3])
    assert torch.allclose(out.patches[2], single.patches[0], atol=1e-5)
    # Same seed, same weights: a tiny model is a function of its seed.
    again = load_backbone("tiny-random", "cpu", (56, 84), seed=0)(frames[:1])
    assert torch.equal(again.scene, out.scene[:1])


def test_dinov2_input_must_fit_patches():
    from hodor_schemas import HodorError

    with pytest.raises(HodorError, match="multiple of its patch size"):
        load_backbone("tiny-random", "cpu", (100, 100))


def test_best_boxes_picks_each_entities_top_query():
    # Two entities, three queries; boxes are normalised cx, cy, w, h.
    scores = torch.tensor([[0.1, 0.8, 0.3], [0.2, 0.1, 0.25]])
    boxes = torch.tensor([
        [[0.5, 0.5, 0.2, 0.2], [0.25, 0.5, 0.5, 0.2], [0.9, 0.9, 0.1, 0.1]],
        [[0.5, 0.5, 0.2, 0.2], [0.1, 0.1, 0.1, 0.1], [0.95, 0.5, 0.3, 0.4]],
    ])
    det = best_boxes(scores, boxes, frame_size=(50, 100), box_scale=(100.0, 50.0), threshold=0.3)
    assert det.found.tolist() == [True, False]  # entity 1's best score 0.25 is under the threshold
    assert det.boxes[0].tolist() == pytest.approx([0.0, 20.0, 50.0, 30.0])
    assert det.boxes[1].tolist() == [0, 0, 0, 0]
    assert det.scores.tolist() == pytest.approx([0.8, 0.25])
    # A box past the frame's edge is clipped to it.
    det = best_boxes(scores[1:], boxes[1:], frame_size=(50, 100), box_scale=(100.0, 50.0), threshold=0.2)
    assert det.boxes[0].tolist() == pytest.approx([80.0, 15.0, 100.0, 35.0])


def test_owlv2_boxes_are_relative_to_the_padded_square():
    scores = torch.tensor([[0.9]])
    boxes = torch.tensor([[[0.5, 0.25, 0.2, 0.1]]])
    # A 50 x 100 frame is padded to 100 x 100: cy 0.25 is pixel row 25, not 12.5.
    det = best_boxes(scores, boxes, frame_size=(50, 100), box_scale=(100.0, 100.0), threshold=0.5)
    assert det.boxes[0].tolist() == pytest.approx([40.0, 20.0, 60.0, 30.0])


@pytest.mark.parametrize("name", ["tiny-random", "tiny-random-owlv2"])
def test_tiny_detectors_run_through_the_real_adapters(name):
    det = load_detector(name, "cpu", box_threshold=0.0, seed=0)
    out = det(_scene(), ["red block", "blue bowl", "cup"])
    assert out.boxes.shape == (3, 4) and out.found.shape == (3,)
    assert (out.boxes[:, 2] >= out.boxes[:, 0]).all() and (out.boxes <= 64).all()
    assert det.provenance.id == name
