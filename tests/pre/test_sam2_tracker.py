"""The tracker factory and SAM 2's video predictor as a tracker (trackers.py).

Plumbing only: the SAM 2 here is the tiny randomly initialised one (`tiny-random`), whose masks mean nothing. The
tests check shapes, validity, the session's prompts and memory, and loading, never the quality of a track.
"""

import numpy as np
import pytest
import torch

from hodor_pre.models import file_sha256
from hodor_pre.source_types import FrameInput
from hodor_pre.stage_configs import TrackerConfig
from hodor_pre.trackers import Sam2Tracker, build_tracker, load_sam2_video
from hodor_pre.tracking import LabelPropagationTracker
from hodor_schemas import HodorError

H, W, K = 40, 56, 3


def frames(n: int, seed: int = 0) -> list[FrameInput]:
    """n frames of a bright square moving right over noise; patches are unused by SAM 2."""
    rng = np.random.default_rng(seed)
    out = []
    for t in range(n):
        image = rng.integers(0, 60, (H, W, 3), dtype=np.uint8)
        image[10:26, 8 + 2 * t : 24 + 2 * t] = 230
        out.append(FrameInput(image=image, patches=torch.zeros(1, 1, 1)))
    return out


def first_masks() -> tuple[torch.Tensor, torch.Tensor]:
    """Object 0 on the square, object 1 not found on the first frame, object 2 a corner region."""
    masks = torch.zeros(K, H, W, dtype=torch.bool)
    masks[0, 10:26, 8:24] = True
    masks[2, 28:40, 36:56] = True
    return masks, torch.tensor([True, False, True])


@pytest.fixture(scope="module")
def sam2():
    """The tiny SAM 2 model and processor, built once (a tracker holds no state between episodes but its session)."""
    return load_sam2_video("tiny-random", "cpu", seed=3)


def tracker(sam2, precision="float32") -> Sam2Tracker:
    model, processor, _ = sam2
    return Sam2Tracker(model, processor, "cpu", precision)


def run(tr, clip, corrections=None):
    """reset on clip[0], step through the rest; corrections: {t: callable(masks, valid) -> (masks, valid)}."""
    masks, valid = first_masks()
    tr.reset(clip[0], masks, valid)
    out = []
    for t, frame in enumerate(clip[1:], start=1):
        masks, valid = tr.step(frame)
        out.append((masks, valid))
        if corrections and t in corrections:
            tr.correct(*corrections[t](masks, valid))
    return out


def test_steps_report_masks_and_validity_of_every_slot(sam2):
    steps = run(tracker(sam2), frames(4))
    for masks, valid in steps:
        assert masks.shape == (K, H, W) and masks.dtype == torch.bool
        assert valid.shape == (K,) and valid.dtype == torch.bool
        np.testing.assert_array_equal(valid, masks.flatten(1).any(1))  # valid exactly where a mask is
        assert not valid[1]  # never prompted: nothing to track
    assert any(v[0] for _, v in steps)


def test_episodes_are_independent_sessions(sam2):
    tr = tracker(sam2)
    clip = frames(3)
    first = run(tr, clip)
    run(tr, frames(3, seed=1))  # another episode in between
    again = run(tr, clip)
    for (m1, v1), (m2, v2) in zip(first, again):
        assert torch.equal(m1, m2) and torch.equal(v1, v2)


def test_an_unchanged_correction_is_no_prompt_and_a_changed_one_is(sam2):
    clip = frames(5)
    plain = run(tracker(sam2), clip)
    same = run(tracker(sam2), clip, {2: lambda m, v: (m, v)})
    for (m1, v1), (m2, v2) in zip(plain, same):
        assert torch.equal(m1, m2) and torch.equal(v1, v2)

    def add_object_1(masks, valid):
        masks, valid = masks.clone(), valid.clone()
        masks[1], valid[1] = False, True
        masks[1, 0:12, 0:12] = True
        return masks, valid

    tr = tracker(sam2)
    revived = run(tr, clip, {2: add_object_1})
    assert tr.session.obj_ids == [0, 2, 1]  # object 1 joined the session at the correction
    assert 2 in tr.session.mask_inputs_per_obj[tr.session.obj_id_to_idx(1)]  # as a mask prompt on frame 2
    for (m1, v1), (m2, v2) in zip(plain[:2], revived[:2]):  # before the correction nothing changed
        assert torch.equal(m1, m2) and torch.equal(v1, v2)
    assert not any(v[1] for _, v in plain) and any(v[1] for _, v in revived[2:])  # after it, object 1 is tracked


def test_forgetting_old_frames_changes_no_output(sam2, monkeypatch):
    model, _, _ = sam2
    # Memory windows of 3 frames (the tiny model's are 7 and 16): what is beyond them goes after 3 steps.
    for owner in (model, model.config):
        monkeypatch.setattr(owner, "num_maskmem", 3)
    monkeypatch.setattr(model.config, "max_object_pointers_in_encoder", 3)
    kept, pruned = tracker(sam2), tracker(sam2)
    assert pruned.horizon == 3
    monkeypatch.setattr(kept, "_forget", lambda: None)
    clip = frames(7)
    for (m1, v1), (m2, v2) in zip(run(kept, clip), run(pruned, clip)):
        assert torch.equal(m1, m2) and torch.equal(v1, v2)
    assert len(kept.session.processed_frames) == 7 and list(pruned.session.processed_frames) == [6]
    for outputs in pruned.session.output_dict_per_obj.values():
        assert sorted(outputs["non_cond_frame_outputs"]) == [4, 5, 6] and list(outputs["cond_frame_outputs"]) == [0]


def test_bfloat16_runs_and_reports_the_same_shapes(sam2):
    (masks, valid), *_ = run(tracker(sam2, "bfloat16"), frames(2))
    assert masks.shape == (K, H, W) and valid.shape == (K,) and not valid[1]


def test_a_saved_checkpoint_loads_as_the_tiny_model_it_was(sam2, tmp_path):
    model, processor, _ = sam2
    model.save_pretrained(tmp_path)
    processor.save_pretrained(tmp_path)
    loaded, provenance = build_tracker("sam2", sam2_model=str(tmp_path))
    assert provenance.as_dict() == {"id": str(tmp_path), "revision": "local", "sha256": file_sha256(tmp_path / "model.safetensors")}
    clip = frames(3)
    for (m1, v1), (m2, v2) in zip(run(tracker(sam2), clip), run(loaded, clip)):
        assert torch.equal(m1, m2) and torch.equal(v1, v2)


def test_the_factory_builds_label_propagation_with_its_settings():
    tr, provenance = build_tracker("propagate", propagation=TrackerConfig(topk=3))
    assert isinstance(tr, LabelPropagationTracker) and tr.config.topk == 3 and provenance is None


def test_bad_tracker_names_and_models_are_one_line_errors(tmp_path):
    with pytest.raises(HodorError, match="unknown tracker 'xmem': choose one of propagate, sam2"):
        build_tracker("xmem")
    with pytest.raises(HodorError, match="cannot load SAM 2 video model") as err:
        build_tracker("sam2", sam2_model=str(tmp_path / "missing"))
    assert "\n" not in str(err.value)
    from transformers import Dinov2Config

    Dinov2Config(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64).save_pretrained(tmp_path)
    with pytest.raises(HodorError, match="is a dinov2 model: use a SAM 2 video checkpoint"):
        build_tracker("sam2", sam2_model=str(tmp_path))
