"""Detection: each detector's own box threshold, recorded as applied, and one object per entity when several
entities' prompts find the same box (hand-made detections)."""

import pytest
import torch

from hodor_pre.detection import best_boxes, load_detector
from hodor_pre.model_ids import TINY, TINY_OWLV2
from hodor_pre.pipeline import EntityPlan, Pipeline
from hodor_pre.precompute_config import PrecomputeConfig, resolve_config

FRAME, SCALE = (100, 100), (100.0, 100.0)
A = [0.30, 0.30, 0.20, 0.20]  # cx, cy, w, h: pixels 20..40
NEAR_A = [0.31, 0.30, 0.20, 0.20]  # shifted by 1 px: IoU 0.90 with A
HALF_A = [0.35, 0.30, 0.20, 0.20]  # shifted by 5 px: IoU 0.60 with A
B = [0.70, 0.70, 0.20, 0.20]  # pixels 60..80


def _detect(scores, boxes, threshold=0.3):
    return best_boxes(torch.tensor(scores), torch.tensor(boxes), FRAME, SCALE, threshold)


def test_a_box_claimed_twice_goes_to_the_higher_score_and_the_other_takes_its_next_best():
    # OWLv2 style: every entity scores the same query boxes; both entities' best query is A.
    det = _detect([[0.6, 0.5], [0.9, 0.4]], [[A, B], [A, B]])
    assert det.found.tolist() == [True, True]
    assert det.boxes[1].tolist() == pytest.approx([20, 20, 40, 40])  # the higher score keeps A
    assert det.boxes[0].tolist() == pytest.approx([60, 60, 80, 80])  # the other takes B, its next best
    assert det.scores.tolist() == pytest.approx([0.5, 0.9])


def test_a_near_duplicate_of_a_taken_box_is_skipped_and_a_partly_overlapping_one_is_not():
    # Grounding DINO style: each prompt has its own queries; entity 1's best is 1 px off entity 0's box.
    det = _detect([[0.9, 0.1, 0.1], [0.8, 0.7, 0.6]], [[A, B, B], [NEAR_A, HALF_A, B]])
    assert det.found.tolist() == [True, True]
    assert det.boxes[0].tolist() == pytest.approx([20, 20, 40, 40])
    assert det.boxes[1].tolist() == pytest.approx([25, 20, 45, 40])  # IoU 0.6 with A: another object


def test_an_entity_with_no_other_box_above_the_threshold_is_not_found():
    det = _detect([[0.9, 0.1], [0.8, 0.2]], [[A, B], [NEAR_A, B]])
    assert det.found.tolist() == [True, False]
    assert det.boxes[1].tolist() == [0, 0, 0, 0]
    assert det.scores[1] == pytest.approx(0.8)  # its best score, for the record


def test_each_detector_has_its_own_default_threshold():
    assert resolve_config("paper", {}).box_threshold is None
    assert load_detector(TINY, "cpu", None).box_threshold == 0.35
    assert load_detector(TINY_OWLV2, "cpu", None).box_threshold == 0.1
    assert load_detector(TINY_OWLV2, "cpu", 0.25).box_threshold == 0.25


def test_the_threshold_applied_is_recorded_with_the_detector():
    cfg = PrecomputeConfig(backbone=TINY, input_size=(28, 28), detector=TINY_OWLV2, sam=TINY)
    pipeline = Pipeline(cfg, EntityPlan(["cup"], {}, mode="named"))
    assert pipeline.models["detector"] == {"id": TINY_OWLV2, "seed": 2, "box_threshold": 0.1}
