"""An exponential moving average of the policy's weights: what checkpoints hold and validation scores.

The raw weights of a behaviour-cloning policy move with the last few batches, so two neighbouring checkpoints
can act quite differently in closed loop. Diffusion policies evaluate an average of the weights instead
(diffusion_policy's EMAModel), and so does `hodor train` by default: after every optimizer step

    ema = decay x ema + (1 - decay) x raw,    decay = min(max_decay, 1 - step ** -power)

for the parameters; buffers (the normalisation statistics) are copied, since an average of them means nothing.
`step` is the 1-based optimizer step, so the first update copies the raw weights (decay 0) and the random
initialisation never enters the average; the decay then grows towards max_decay, fast at first, so early
averages follow training closely. This is EMAModel's schedule with inv_gamma 1, counted from the first update
(EMAModel's counter starts one update later).
"""

from __future__ import annotations

import copy

import torch


def ema_decay(step: int, power: float, max_decay: float) -> float:
    """The weight of the average's previous value in the update after (1-based) optimizer `step`."""
    return min(max_decay, 1.0 - step ** -power)


class EMA:
    """The moving average of `policy`'s weights, kept in `model`, a frozen copy of the policy in eval mode.

    Its state is its weights alone (the decay depends only on the step), so a checkpoint's model.safetensors
    is enough to resume it.
    """

    def __init__(self, policy: torch.nn.Module, power: float, max_decay: float) -> None:
        self.model = copy.deepcopy(policy).eval().requires_grad_(False)
        self.power, self.max_decay = power, max_decay

    def decay(self, step: int) -> float:
        return ema_decay(step, self.power, self.max_decay)

    @torch.no_grad()
    def update(self, policy: torch.nn.Module, step: int) -> None:
        """Move the average towards `policy`'s weights after optimizer step `step`."""
        decay = self.decay(step)
        for average, raw in zip(self.model.parameters(), policy.parameters()):
            average.mul_(decay).add_(raw, alpha=1.0 - decay)
        for average, raw in zip(self.model.buffers(), policy.buffers()):
            average.copy_(raw)
