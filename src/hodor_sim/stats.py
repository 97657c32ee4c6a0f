"""Binomial statistics for success rates: Wilson intervals and the effect a sample size can detect."""

from __future__ import annotations

import math

Z_95 = 1.959963984540054  # two-sided 95 %
Z_80_POWER = 0.8416212335729143  # one-sided 80 % power


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a success rate; (0, 1) when there are no trials.

    Preferred to the normal approximation because it stays inside [0, 1] and keeps its coverage at the
    rates of 0 and 1 that small policy evaluations often give.
    """
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def detectable_difference(trials_per_arm: int, base_rate: float = 0.5) -> float:
    """Smallest difference of two success rates that a two-sided 5 % test detects with 80 % power, with
    `trials_per_arm` rollouts on each side (normal approximation, worst case at a base rate of 0.5)."""
    if trials_per_arm == 0:
        return 1.0
    return (Z_95 + Z_80_POWER) * math.sqrt(2 * base_rate * (1 - base_rate) / trials_per_arm)
