"""The settings of precompute's stages (part candidates, part rules, label propagation), apart from the stages'
code, so that the settings and their help are read without importing torch (the `hodor` CLI builds its options
from them)."""

from __future__ import annotations

from dataclasses import dataclass

from hodor_schemas import HodorError
from hodor_schemas.settings import setting


def precompute_setting(default, *, help: str, flag: str | None = None):
    """A setting of precompute (`hodor_schemas.settings.setting`): an option of `hodor precompute` only, as LeRobot's
    commands take none."""
    return setting(default, help=help, flag=flag, lerobot=None)


@dataclass(frozen=True)
class AutoMaskConfig:
    """Settings of the automatic mask generator (segment-anything's defaults unless stated)."""

    points_per_side: int = precompute_setting(32, help="""Of SAM's automatic masks: the point grid's density over the
        whole frame, where `objects` all proposes objects, and where the part candidates come from with
        `points_per_object` 0; the cost grows with its square.""")
    points_per_object: int = precompute_setting(8, help="""Of SAM's automatic masks: points per side of the grid laid
        over each object's box for its part candidates (0: the whole frame's grid, the paper's). 8 gives 64 prompts per
        object, one decoder batch, whatever its size: the whole frame's density of 32 for a box a quarter of the frame's
        side, more for a smaller one, less for a larger one (whose parts are larger).""")
    points_per_batch: int = 64
    pred_iou_thresh: float = 0.88
    stability_score_thresh: float = 0.95
    stability_score_offset: float = 1.0
    box_nms_thresh: float = 0.7

    def __post_init__(self) -> None:
        if self.points_per_side < 1:
            raise HodorError(f"`points_per_side` {self.points_per_side} must be at least 1")
        if self.points_per_object < 0:
            raise HodorError(f"`points_per_object` {self.points_per_object} must be 0 (the whole frame's grid) or more")
        if self.points_per_batch < 1:
            raise HodorError(f"automatic-mask points_per_batch {self.points_per_batch} must be at least 1")


@dataclass(frozen=True)
class PartRules:
    inside: float = precompute_setting(0.5, flag="--part-inside", help="""Fraction of a part candidate's area that must
        lie inside an object's mask.""")
    same_iou: float = 0.9
    """IoU with the object above which a candidate is the object itself."""
    max_parts: int = precompute_setting(4, help="""M: part slots per object (why the offline preset's is 6:
        docs/methods/parts.md).""")

    def __post_init__(self) -> None:
        if not 0 <= self.inside < 1:
            raise HodorError(f"`inside` {self.inside:g} must be in [0, 1): the fraction of a part that lies inside its object")
        if not 0 < self.same_iou <= 1:
            raise HodorError(f"part rule same_iou {self.same_iou:g} must be in (0, 1]")
        if self.max_parts < 0:
            raise HodorError(f"`max_parts` {self.max_parts} must be 0 (no part slots) or more")


@dataclass
class TrackerConfig:
    """Label propagation settings (propagation defaults: DINO's DAVIS evaluation)."""

    topk: int = 5
    """Patches of the context a target patch takes its labels from."""
    radius: int = 12
    """Half-width, in patches, of the square window searched around a patch (DINO's
    size_mask_neighborhood)."""
    n_last_frames: int = 7
    """Recent frames in the context, besides the anchor (the first frame, or the last corrected one)."""
    temperature: float = 0.1
    """Softmax temperature on cosine similarities (DINO weights neighbours by exp(similarity / 0.1))."""
    pixel_topk: int = 5
    """Sources (matched patch x offset) a pixel takes its label from: the best by patch weight x colour
    agreement."""
    anchor_weight: float = 10.0
    """Factor on the votes of the anchor's patches (the first frame's, or the last correction's), whose
    labels are given rather than propagated. The recent frames only pass labels on, so a still pixel whose
    recent sources agree with it keeps their label, pulled towards the anchor's by the anchor's vote and
    towards the background by `unmatched_weight`: it settles at anchor vote / (anchor vote + unmatched_weight).
    When something comes close to an object (the arm beside a knob), a CNN's features of the object's cells
    change, the recent frames match them far better than the anchor, and the softmax leaves the anchor
    little of the vote (0.2 % for a knob pixel's own anchor patch, 38 % for the last frame's, in a tuning
    episode): times 3 that is below `unmatched_weight`, and pixels that the finger once left half-labelled
    fall to the background while they show the knob. 10, measured on tuning recordings: the bottom burner's
    IoU rises from 0.81 to 0.89 and the other four objects' stay within 0.001 (6 and 20 do a little worse)."""
    shift: float = 0.5
    """Sub-cell offsets at which source pixels are also read, as a fraction of a cell: -shift, 0 and +shift
    cells on each axis (9 offsets; 0: the same place in the matched patch only). Matched patches move in
    whole cells; an object smaller than a cell that moves needs these to keep its leading edge."""
    shift_weight: float = 0.5
    """Weight of a source pixel read at a shifted offset, against 1 at its own place: where colours cannot
    tell (a border between two similar colours), the unshifted source decides, so that still pixels keep
    their labels exactly."""
    colour_sigma: float = 0.05
    """Scale of the colour agreement between a pixel and a source pixel: exp(-d^2 / (2 sigma^2)), d their
    RGB distance with channels in [0, 1] (0.05: about 13 grey levels per channel)."""
    unmatched_weight: float = 0.01
    """Weight of the background in every pixel's vote, against source weights that sum to at most 1: a
    pixel whose colour agrees with none of its sources (best agreement below this, a distance beyond about
    3 sigma) becomes background, which is how an occluder's pixels leave an object."""
    min_area_ratio: float = 0.2
    """An object whose soft area (its label mass, in pixels) falls below this fraction of its reference
    area (the first frame's, or the last correction's) is invalid on that frame."""
    min_confidence: float = 0.3
    """An object whose mean label probability over its own mask falls below this is invalid on that frame:
    its label has spread thin instead of staying on one region."""

    def __post_init__(self):
        checks = (
            ("topk", self.topk >= 1, ">= 1"), ("pixel_topk", self.pixel_topk >= 1, ">= 1"), ("radius", self.radius >= 0, ">= 0"),
            ("n_last_frames", self.n_last_frames >= 0, ">= 0"), ("temperature", self.temperature > 0, "> 0"),
            ("anchor_weight", self.anchor_weight > 0, "> 0"), ("shift", 0 <= self.shift < 1, "in [0, 1)"), ("shift_weight", 0 < self.shift_weight <= 1, "in (0, 1]"), ("colour_sigma", self.colour_sigma > 0, "> 0"), ("unmatched_weight", self.unmatched_weight >= 0, ">= 0"),
            ("min_area_ratio", 0 <= self.min_area_ratio <= 1, "in [0, 1]"),
            ("min_confidence", 0 <= self.min_confidence <= 1, "in [0, 1]"),
        )
        for name, ok, rule in checks:
            if not ok:
                raise HodorError(f"tracker setting {name} must be {rule}, got {getattr(self, name)}")
