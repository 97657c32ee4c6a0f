"""Normalisation of actions and state with statistics from the cache, kept as buffers of the policy."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

EPS = 1e-6


class Normalizer(nn.Module):
    """x_norm = (x - shift) / scale, with (shift, scale) = (mean, std) or ((max+min)/2, (max-min)/2).

    The buffers travel with the policy's state dict, so a checkpoint normalises exactly as in training.
    Dimensions that never vary (scale below EPS) keep scale 1: they normalise to a constant instead of
    dividing by zero.
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("shift", torch.zeros(dim))
        self.register_buffer("scale", torch.ones(dim))

    @torch.no_grad()
    def set_stats(self, stats: dict[str, np.ndarray], mode: str) -> None:
        """Fill the buffers from cache statistics {mean, std, min, max} (each (dim,)) for mode mean_std or min_max."""
        s = {k: torch.as_tensor(np.asarray(v, np.float64)) for k, v in stats.items()}
        shift, scale = (s["mean"], s["std"]) if mode == "mean_std" else ((s["max"] + s["min"]) / 2, (s["max"] - s["min"]) / 2)
        self.shift.copy_(shift)
        self.scale.copy_(torch.where(scale < EPS, torch.ones_like(scale), scale))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (..., dim) -> (..., dim)
        return (x - self.shift) / self.scale

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:  # (..., dim) -> (..., dim)
        return x * self.scale + self.shift
