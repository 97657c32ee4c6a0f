"""The batch the training loader produces and the policy reads, apart from both so neither imports the other.

A batch of B frames (the fields of each camera are those of its levels, see hodor_schemas.slots.LEVEL_FIELDS,
with the shapes of `SlotTree` plus a leading B):

    batch["trees"][camera_key]["object_feature"]  (B, K, D) ... as in SlotTree
    batch["state"]           (B, S)       unnormalised, when the policy has a state token
    batch["privileged"]      (B, E)       unnormalised privileged state, when the policy has that token (the oracle)
    batch["action"]          (B, H, A)    unnormalised targets (training only)
    batch["action_is_pad"]   (B, H) bool  targets past the episode's end (training only)
"""

from __future__ import annotations

from typing import Any

import torch

Batch = dict[str, Any]


def batch_to(batch: Batch, device: torch.device) -> Batch:
    """Move every tensor of a (nested) batch to `device`."""
    if isinstance(batch, dict):
        return {k: batch_to(v, device) for k, v in batch.items()}
    return batch.to(device, non_blocking=True)
