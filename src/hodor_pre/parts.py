"""Part discovery: which of a frame's SAM masks are parts of which task object.

A candidate mask is a part of the object that holds more than `inside` of its area (of the one holding more,
when two do), unless it is the object itself (IoU above `same_iou`); each object keeps its `max_parts` largest
parts. The rules, the cap's choice and what the simulator's parts measure: docs/methods/parts.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .stage_configs import PartRules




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
