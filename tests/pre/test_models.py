"""Model adapters: tiny random models built through the same loaders as the real ones; the batched
automatic-mask path against segment-anything's own generator, and its grid over the objects' boxes against
the whole frame's; detector output parsing with injected outputs."""

import numpy as np
import pytest
import torch

from hodor_pre.backbone import load_backbone
from hodor_pre.detection import best_boxes, load_detector
from hodor_pre.parts import assign_parts
from hodor_pre.segmentation import FrameSegmenter, box_point_grid, load_sam
from hodor_pre.stage_configs import AutoMaskConfig, PartRules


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


class _RegionDecoder(torch.nn.Module):
    """A segmenter that knows the scene: a point's three masks are the part under it (else the object or the
    background under it), the object under it (or the background) and the whole frame, the last with a predicted
    IoU under the default filter. Any point on a part proposes exactly that part, wherever a grid puts it."""

    def __init__(self, parts: np.ndarray, objects: np.ndarray, scale: float):
        super().__init__()
        self.parts, self.objects = torch.as_tensor(parts), torch.as_tensor(objects)  # (h, w) labels at low res, 0: none
        self.scale = scale  # resized-frame pixels per low-res pixel

    def forward(self, image_embeddings, image_pe, sparse_prompt_embeddings, dense_prompt_embeddings, multimask_output):
        h, w = self.parts.shape
        xy = (sparse_prompt_embeddings[:, 0] / self.scale).long()  # (B, 2) low-res column, row
        col, row = xy[:, 0].clamp(0, w - 1), xy[:, 1].clamp(0, h - 1)
        part, obj = self.parts[row, col][:, None, None], self.objects[row, col][:, None, None]  # (B, 1, 1)
        on_object = self.objects[None] == obj  # (B, h, w)
        first = torch.where(part > 0, self.parts[None] == part, on_object)
        masks = torch.stack([first, on_object, torch.ones_like(on_object)], 1)  # (B, 3, h, w)
        return masks.float() * 16 - 8, torch.tensor([[0.96, 0.92, 0.5]]).expand(len(xy), 3)


def _labelled_scene(size=64):
    """Part and object labels of a frame: a cabinet (two doors, a thin handle) and a small knob (a disk, a thin
    bar), both task objects, and a shelf (two parts) that is not."""
    parts, objects = np.zeros((size, size), np.int64), np.zeros((size, size), np.int64)
    objects[4:28, 4:36] = 1  # cabinet: 24 x 32
    parts[6:26, 6:19], parts[6:26, 21:34], parts[14:20, 22:24] = 1, 2, 3  # left door, right door, handle (6 x 2)
    objects[40:48, 44:52] = 2  # knob: 8 x 8
    parts[40:48, 44:52], parts[43:45, 45:51] = 4, 5  # disk, bar (2 x 6)
    objects[36:60, 4:30] = 3  # shelf, not in the task
    parts[38:58, 6:16], parts[38:58, 18:28] = 6, 7
    return parts, objects


def _count_decoder_calls(sam) -> list[int]:
    """Prompts per mask-decoder call, recorded as they happen."""
    calls: list[int] = []
    sam.mask_decoder.register_forward_pre_hook(
        lambda module, args, kwargs: calls.append(len(kwargs["sparse_prompt_embeddings"])), with_kwargs=True
    )
    return calls


def test_grid_over_the_objects_finds_every_part_the_whole_frame_grid_finds():
    sam = load_sam("tiny-random", "cpu", seed=0)[0]
    parts, objects = _labelled_scene()
    sam.prompt_encoder = _PointPrompts()
    sam.mask_decoder = _RegionDecoder(parts, objects, 4.0)  # a 64 px frame is resized to 256, low res 64: one to one
    calls = _count_decoder_calls(sam)
    seg = FrameSegmenter(sam, AutoMaskConfig(points_per_side=16, points_per_object=8))  # the default filters and NMS
    seg.select(seg.embed(np.zeros((1, 64, 64, 3), np.uint8)), 0)
    object_masks = torch.from_numpy(np.stack([objects == 1, objects == 2, objects == 3]))  # (3, 64, 64)
    object_valid = torch.tensor([True, True, False])  # the shelf is no task object: no points, no parts
    rules = PartRules(max_parts=8)
    whole = assign_parts(object_masks, object_valid, seg.automatic_masks()[0], rules)
    assert calls == [64] * 4
    inside = assign_parts(object_masks, object_valid, seg.part_masks(object_masks, object_valid)[0], rules)
    assert calls[4:] == [64, 64]  # 8 x 8 points in each of the two boxes
    found, kept = whole.masks[whole.valid].flatten(1).float(), inside.masks[inside.valid].flatten(1).float()
    inter = found @ kept.T
    iou = inter / (found.sum(1)[:, None] + kept.sum(1)[None] - inter)
    assert len(found) == 4  # the doors, the handle and the knob's disk; the frame grid steps over the bar
    assert (iou.max(1).values > 0.9).all()
    assert torch.equal(inside.parent[inside.valid][iou.argmax(1)], whole.parent[whole.valid])
    bar = torch.from_numpy(parts == 5).flatten().float()
    assert len(kept) == 5 and (kept == bar).all(1).any()  # the knob's own grid lands on the bar


def test_grid_over_aligned_boxes_is_the_whole_frame_grid_inside_them(tiny_sam):
    frame_grid = box_point_grid(np.array([[0, 0, 64, 64]], np.float32), 16)  # cells of 4 px
    boxes = np.array([[8, 12, 24, 28], [40, 0, 56, 16]], np.float32)  # 4 x 4 cells each
    points = box_point_grid(boxes, 4)
    assert points.shape == (32, 2)
    inside = ((frame_grid[:, None] >= boxes[None, :, :2]) & (frame_grid[:, None] < boxes[None, :, 2:])).all(2).any(1)
    assert sorted(map(tuple, points)) == sorted(map(tuple, frame_grid[inside]))
    # The same prompts through the real (random) decoder give the same masks: no filter and no NMS, so that every
    # mask of the boxes' points is kept by both.
    cfg = AutoMaskConfig(points_per_side=16, points_per_object=4, pred_iou_thresh=0, stability_score_thresh=0, box_nms_thresh=1.0)
    seg = FrameSegmenter(tiny_sam, cfg)
    seg.select(seg.embed(_scene()[None]), 0)
    whole, _ = seg.automatic_masks()
    restricted, _ = seg.automatic_masks(boxes)
    assert whole.shape[0] == 3 * 256 and restricted.shape[0] == 3 * 32
    assert len(torch.unique(restricted.flatten(1), dim=0)) > 10  # masks that differ, so that matching means something
    a, b = restricted.flatten(1).float(), whole.flatten(1).float()
    inter = a @ b.T
    iou = inter / (a.sum(1)[:, None] + b.sum(1)[None] - inter).clamp_min(1)
    assert (iou.max(1).values > 0.99).all()


def test_part_masks_prompt_only_valid_nonempty_objects(tiny_sam):
    calls = _count_decoder_calls(tiny_sam)
    embeddings = FrameSegmenter(tiny_sam, AutoMaskConfig()).embed(_scene()[None])
    masks = torch.zeros((4, 64, 64), dtype=torch.bool)
    masks[0, 8:30, 6:28] = masks[1, 36:60, 30:62] = masks[3, 0:10, 0:10] = True
    valid = torch.tensor([True, True, True, False])  # slot 2 valid but empty (lost by the tracker), slot 3 not valid
    seg = FrameSegmenter(tiny_sam, AutoMaskConfig(points_per_side=16, points_per_object=8, pred_iou_thresh=0, stability_score_thresh=0))
    seg.select(embeddings, 0)
    seg.automatic_masks()
    assert calls == [64] * 4  # 256 points
    candidates, _ = seg.part_masks(masks, valid)
    assert calls[4:] == [64, 64] and candidates.shape[1:] == (64, 64)
    empty, iou = seg.part_masks(masks, torch.zeros(4, dtype=torch.bool))
    assert len(calls) == 6 and empty.shape == (0, 64, 64) and iou.shape == (0,)
    whole_frame = FrameSegmenter(tiny_sam, AutoMaskConfig(points_per_side=4, points_per_object=0))  # the paper's grid
    whole_frame.select(embeddings, 0)
    whole_frame.part_masks(masks, valid)
    assert calls[6:] == [16]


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
