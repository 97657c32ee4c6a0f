"""Part discovery: which of a frame's SAM masks are parts of which task object.

Rules (the paper's, with the tie and identity cases made explicit):
- a candidate mask is a part of object i when more than `inside` (0.5) of the candidate's own area lies
  inside object i's mask;
- a candidate claimed by two objects goes to the one that holds more of it (the first on a tie);
- a candidate whose IoU with its object exceeds `same_iou` (0.9) is the object itself, not a part;
- each object keeps at most `max_parts` parts, largest first.

The paper's parts are an unordered set and so is what the policy reads (part tokens carry their parent's
embedding, no index of their own). Which parts a cap keeps is this project's choice, a departure from the
paper only where the cap binds: SAM proposes dozens of masks, and its largest are kept (M = 4).

With the simulator's parts (the `offline` preset) the cap is set above every kitchen object's count, so it
never binds and no order is needed. Measured on the first frame of random-layout episodes (seeds 0-4, default
camera, 224 px), parts the simulator proposes / visible, and the part holding the site the expert acts on:
  microwave      6 / 5: body 2309-2874 px, door 1262-1407, window 742-812, handle 148-167 (microhandle_site),
                 button 42; the feet are hidden;
  slide cabinet  3 / 3: frame 3000-3358, door 1963-2187, handle 210-247 (slide_site);
  hinge cabinet  5 / 5: left door 2368-2658, right door 2015-2256, carcass 1505-1757, left handle 240-270,
                 right handle 233-265 (hinge_site2, the one its task pulls);
  light switch   3 / 2: base 44-47, lever 42-47 (light_site); the block behind is hidden;
  bottom burner  3 / 2: knob bar 39-48 (knob2_site), knob disk 52-64; the burner is hidden.
At M = 4, largest first, the hinge cabinet's right handle is dropped on all five: it is the smallest of its
five parts, by 1-3 % against the left one. (The microwave's handle is the fourth largest of its five visible
parts, kept because the feet are hidden.) No order saves it at M = 4: the five parts are disjoint and each is
a distinct thing, so keeping both handles drops a door or the carcass, and round-robin over the three bodies
gives the fourth slot to the larger handle, the left one. M = 6, the largest count of any kitchen object (the
microwave's; the kettle has 4), keeps them all. Its cost: P = K x M part slots, 6 instead of 4 per object,
each about 13.4 kB per frame uncompressed (a 416-d float16 feature, a 112 x 112 mask).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from hodor_schemas import HodorError


@dataclass(frozen=True)
class PartRules:
    inside: float = 0.5
    """Fraction of a candidate's area that must lie inside an object's mask."""
    same_iou: float = 0.9
    """IoU with the object above which a candidate is the object itself."""
    max_parts: int = 4
    """M: part slots per object (the `offline` preset's is 6: see above)."""

    def __post_init__(self) -> None:
        if not 0 <= self.inside < 1:
            raise HodorError(f"--part-inside {self.inside:g} must be in [0, 1): the fraction of a part that lies inside its object")
        if not 0 < self.same_iou <= 1:
            raise HodorError(f"part rule same_iou {self.same_iou:g} must be in (0, 1]")
        if self.max_parts < 0:
            raise HodorError(f"--max-parts {self.max_parts} must be 0 (no part slots) or more")


@dataclass
class PartSlots:
    masks: torch.Tensor  # (K*M, H, W) bool; object i's parts sit in slots i*M .. i*M + M - 1
    valid: torch.Tensor  # (K*M,) bool
    parent: torch.Tensor  # (K*M,) int64, object index of a valid part, -1 where invalid


def assign_parts(object_masks: torch.Tensor, object_valid: torch.Tensor, candidates: torch.Tensor, rules: PartRules) -> PartSlots:
    """object_masks (K, H, W) bool, object_valid (K,) bool, candidates (N, H, W) bool -> PartSlots."""
    k, h, w = object_masks.shape
    m = rules.max_parts
    slots = PartSlots(
        masks=torch.zeros((k * m, h, w), dtype=torch.bool),
        valid=torch.zeros(k * m, dtype=torch.bool),
        parent=torch.full((k * m,), -1, dtype=torch.int64),
    )
    if candidates.shape[0] == 0 or k == 0 or m == 0:
        return slots
    cand = candidates.flatten(1).float()  # (N, HW)
    objs = (object_masks & object_valid[:, None, None]).flatten(1).float()  # (K, HW)
    inter = cand @ objs.T  # (N, K) pixel counts
    area = cand.sum(1)  # (N,)
    obj_area = objs.sum(1)  # (K,)
    best = inter.argmax(1)  # (N,) first maximum on ties
    held = inter.gather(1, best[:, None])[:, 0]
    iou = held / (area + obj_area[best] - held).clamp_min(1)
    accepted = (held > rules.inside * area) & (iou <= rules.same_iou) & (area > 0)
    for i in range(k):  # K is the number of task objects: a handful
        mine = torch.nonzero(accepted & (best == i))[:, 0]
        mine = mine[torch.argsort(area[mine], descending=True, stable=True)][:m]
        n = len(mine)
        slots.masks[i * m : i * m + n] = candidates[mine]
        slots.valid[i * m : i * m + n] = True
        slots.parent[i * m : i * m + n] = i
    return slots
