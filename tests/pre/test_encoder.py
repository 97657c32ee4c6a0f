"""The online path (reset, then step per frame) and the batched episode path give the same slot trees."""

import numpy as np
import pytest

from hodor_pre.backbone import load_backbone
from hodor_pre.detection import load_detector
from hodor_pre.encoder import SlotTreeEncoder, encode_lockstep
from hodor_pre.segmentation import FrameSegmenter, load_sam
from hodor_pre.source_types import EpisodeStart
from hodor_pre.sources import SamTrackSource
from hodor_pre.stage_configs import AutoMaskConfig, PartRules
from hodor_pre.tracking import LabelPropagationTracker
from hodor_testing.toy_dataset import draw_scene

ENTITIES = ["red block", "blue bowl"]


def _encoder(store_dense=False, slot_features="pooled", read_objects=None):
    backbone = load_backbone("tiny-random", "cpu", (56, 56), seed=0)
    sam, _ = load_sam("tiny-random", "cpu", seed=1)
    detector = load_detector("tiny-random", "cpu", box_threshold=0.0, seed=2)
    source = SamTrackSource(
        FrameSegmenter(sam, AutoMaskConfig(points_per_side=4, pred_iou_thresh=0, stability_score_thresh=0)),
        LabelPropagationTracker(), ENTITIES, detector,
    )
    return SlotTreeEncoder(
        backbone, source, len(ENTITIES), PartRules(max_parts=3), (32, 32), store_dense=store_dense, slot_features=slot_features,
        read_objects=read_objects,
    )


def _frames(n=6, size=64):
    return np.stack([draw_scene(size, np.array([0.25 + 0.5 * t / max(1, n - 1), 0.35]), np.array([0.7, 0.7]), (220, 40, 40), 1.0) for t in range(n)])


@pytest.mark.parametrize("slot_features", ["pooled", "masked-crop"])
def test_online_equals_batched(slot_features):
    frames = _frames()
    episode = EpisodeStart(task="put the red block in the blue bowl", active=np.array([True, True]))
    batched = _encoder(slot_features=slot_features).encode_episode(frames, episode, batch_size=4)
    enc = _encoder(slot_features=slot_features)
    online = [enc.reset(frames[0], episode)] + [enc.step(f) for f in frames[1:]]
    for t, tree in enumerate(online):
        ref = batched.frame(t)
        np.testing.assert_array_equal(tree.object_valid, ref.object_valid)
        np.testing.assert_array_equal(tree.object_mask, ref.object_mask)
        np.testing.assert_array_equal(tree.part_valid, ref.part_valid)
        np.testing.assert_array_equal(tree.part_parent, ref.part_parent)
        np.testing.assert_allclose(tree.scene_feature, ref.scene_feature, atol=1e-4)
        np.testing.assert_allclose(tree.object_feature, ref.object_feature, atol=1e-4)
        np.testing.assert_allclose(tree.part_feature, ref.part_feature, atol=1e-4)
        np.testing.assert_allclose(tree.object_box, ref.object_box, atol=1e-6)


def test_episodes_encoded_in_lockstep_keep_their_own_tracks():
    """Two episodes (objects moving apart in opposite directions) encoded together by forks of one encoder, the
    second starting two frames after the first, give the trees each gives alone."""
    episode = EpisodeStart(task="put the red block in the blue bowl", active=np.array([True, True]))
    left_to_right, right_to_left = _frames(), _frames()[::-1]
    alone = []
    for frames in (left_to_right, right_to_left[:4]):
        enc = _encoder()
        alone.append([enc.reset(frames[0], episode)] + [enc.step(f) for f in frames[1:]])
    first = _encoder()
    encoders = [first, first.fork()]
    assert encoders[1].backbone is first.backbone and encoders[1].source.tracker is not first.source.tracker
    together = [[], []]
    for t in range(len(left_to_right)):
        if t < 2:  # the second episode has not started yet
            together[0] += encode_lockstep(encoders[:1], left_to_right[t : t + 1], [{}], [episode if t == 0 else None])
            continue
        a, b = encode_lockstep(encoders, np.stack([left_to_right[t], right_to_left[t - 2]]), [{}, {}], [None, episode if t == 2 else None])
        together[0].append(a)
        together[1].append(b)
    for got, expected in zip(together, alone):
        assert len(got) == len(expected)
        for tree, ref in zip(got, expected):
            np.testing.assert_array_equal(tree.object_mask, ref.object_mask)
            np.testing.assert_array_equal(tree.part_valid, ref.part_valid)
            np.testing.assert_allclose(tree.object_feature, ref.object_feature, atol=1e-4)
            np.testing.assert_allclose(tree.scene_feature, ref.scene_feature, atol=1e-4)
    assert not np.array_equal(together[0][3].object_mask, together[1][1].object_mask)  # the two episodes' tracks differ


def test_tree_shapes_and_invalid_entities():
    frames = _frames(3)
    enc = _encoder(store_dense=True)
    tree = enc.encode_episode(frames, EpisodeStart(task="put the bowl away", active=np.array([False, True])))
    assert tree.object_feature.shape == (3, 2, 32) and tree.part_feature.shape == (3, 6, 32)
    assert tree.dense_feature.shape == (3, 4, 4, 32) and tree.object_mask.shape == (3, 2, 32, 32)
    assert not tree.object_valid[:, 0].any()  # not in the task: never detected, an invalid slot
    assert not tree.part_valid[:, :3].any()  # and so are its parts
    assert (tree.part_parent[tree.part_valid] == 1).all()


def test_step_before_reset_is_refused():
    with pytest.raises(RuntimeError, match="reset"):
        _encoder().step(_frames(1)[0])


class _Refusing:
    """An object source that fails whenever it is asked."""

    def __getattr__(self, name):
        raise AssertionError(f"the source was asked: {name}")


def test_an_encoder_that_reads_no_object_never_asks_its_source():
    # A scene-only policy online: its trees are those the source's masks, every one emptied, give.
    frames = _frames(3)
    episode = EpisodeStart(task="put the red block in the blue bowl", active=np.array([True, True]))
    asked = _encoder(read_objects=(False, False))
    asked.asks_source = True  # the source is run and its masks emptied afterwards
    reference = [asked.reset(frames[0], episode)] + [asked.step(f) for f in frames[1:]]
    enc = _encoder(read_objects=(False, False))
    enc.source = _Refusing()
    online = [enc.reset(frames[0], episode)] + [enc.step(f) for f in frames[1:]]
    seen = _encoder().encode_episode(frames, episode)
    assert seen.object_valid.any() and seen.part_valid.any()  # there are objects and parts to leave out
    for tree, ref in zip(online, reference):
        for name in ("object_valid", "object_feature", "object_box", "object_mask", "part_valid", "part_feature", "part_box",
                     "part_parent", "part_mask"):
            np.testing.assert_array_equal(getattr(tree, name), getattr(ref, name), err_msg=name)
        np.testing.assert_allclose(tree.scene_feature, ref.scene_feature, atol=1e-6)
        assert not tree.object_valid.any() and (tree.part_parent == -1).all()
