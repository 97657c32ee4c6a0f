"""Statistics for success rates measured on a crossed design: training runs x evaluation starts.

Every policy of a task is evaluated from the same starts (episode seeds) and every run of a cell is a
separate training seed, so a cell's outcomes are a 0/1 matrix (runs, starts) whose episodes are not
independent: a hard start fails for most runs, and an unlucky run fails most starts. Counting episodes as
binomial trials then overstates the precision. Hence:

- `cluster_bootstrap`: a two-level (pigeonhole) bootstrap that resamples runs and starts, with the starts
  of one task and scene resampled jointly for every policy in the statistic (so paired differences keep
  their pairing) and the runs of each policy independently (different policies are different runs);
- `clustered_variance` and `design_effect`: the variance of the same statistics by the method of moments,
  for the power statement (the bootstrap is conservative, see `cluster_bootstrap`, so power uses these);
- `wilson_interval` and `detectable_difference`: the binomial (independent episodes) reference.

A statistic is a weighted sum of cell means, sum_k weight_k * mean(outcomes_k): a rate (one term), a rate
pooled over cells (weights 1/K) or a difference (weights +1/K and -1/K).
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from dataclasses import dataclass

import numpy as np

Z_95 = 1.959963984540054  # two-sided 95 %
Z_80_POWER = 0.8416212335729143  # one-sided 80 % power


@dataclass(frozen=True)
class Term:
    """One cell of a statistic: its outcome matrix, its weight, and the key of the starts it was evaluated
    from (terms with the same key share their starts: column j is the same start in each)."""

    outcomes: np.ndarray
    """0/1 (or any real) outcomes, shape (runs, starts)."""
    weight: float = 1.0
    starts: Hashable = 0


def estimate(terms: Sequence[Term]) -> float:
    return float(sum(t.weight * np.mean(t.outcomes) for t in terms))


def _groups(terms: Sequence[Term]) -> dict[Hashable, int]:
    """Number of starts of each start key, in the order the keys first appear (which fixes the draws)."""
    sizes: dict[Hashable, int] = {}
    for t in terms:
        if sizes.setdefault(t.starts, t.outcomes.shape[1]) != t.outcomes.shape[1]:
            raise ValueError(f"terms sharing starts {t.starts!r} have different numbers of starts")
    return sizes


def _counts(rng: np.random.Generator, n: int, resamples: int) -> np.ndarray:
    """How often each of n items is drawn in each resample of n with replacement, shape (resamples, n)."""
    return rng.multinomial(n, np.full(n, 1.0 / n), size=resamples).astype(float)


def resampled_means(terms: Sequence[Term], resamples: int = 2000, seed: int = 0) -> np.ndarray:
    """Each term's mean in each resample of the two-level bootstrap, shape (resamples, terms).

    A resample draws the runs of each term and the starts of each start key with replacement; its mean of a
    term is w_runs @ outcomes @ w_starts / (runs * starts) with the draw counts as weights, so all resamples
    are a few matrix products instead of a Python loop. Deterministic for a seed.
    """
    rng = np.random.default_rng(seed)
    start_counts = {key: _counts(rng, size, resamples) for key, size in _groups(terms).items()}
    means = np.zeros((resamples, len(terms)))
    for i, t in enumerate(terms):
        runs, starts = t.outcomes.shape
        per_start = _counts(rng, runs, resamples) @ np.asarray(t.outcomes, dtype=float)  # (resamples, starts)
        means[:, i] = np.einsum("bs,bs->b", per_start, start_counts[t.starts]) / (runs * starts)
    return means


def cluster_bootstrap(terms: Sequence[Term], resamples: int = 2000, seed: int = 0,
                      level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of the statistic under the two-level bootstrap (`resampled_means`).

    Resampling both ways counts the episode-level noise up to three times (Owen 2007, "The pigeonhole
    bootstrap"): the interval is conservative, by at most a factor of about sqrt(3) in width when the episodes
    are in fact independent, and close to exact when runs or starts dominate the variance, which is the case
    the binomial interval gets wrong.
    """
    stats = resampled_means(terms, resamples, seed) @ np.array([t.weight for t in terms])
    alpha = (1 - level) / 2
    low, high = np.quantile(stats, [alpha, 1 - alpha])
    return float(low), float(high)


def ratio_bootstrap(terms: Sequence[Term], numerator: Sequence[float], denominator: Sequence[float],
                    resamples: int = 2000, seed: int = 0, level: float = 0.95) -> tuple[float, tuple[float, float], float]:
    """(estimate, percentile interval, undefined share) of a ratio of two weighted sums of the same terms'
    means, both taken on the same resamples, as the gap closure (rep - low) / (high - low) needs.

    Where a resample's denominator is not positive the ratio is undefined; it counts as +-inf by the sign of
    its numerator, so an interval bound that falls there is infinite (the data cannot bound it).
    """
    num, den = np.asarray(numerator, float), np.asarray(denominator, float)
    means = np.array([[np.mean(t.outcomes) for t in terms]])
    draws = np.vstack([means, resampled_means(terms, resamples, seed)])  # (1 + resamples, terms)
    top, bottom = draws @ num, draws @ den
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(bottom > 0, top / bottom, np.where(top >= 0, np.inf, -np.inf))
    alpha = (1 - level) / 2
    low, high = np.quantile(ratio[1:], [alpha, 1 - alpha], method="inverted_cdf")
    estimate_ = float(ratio[0]) if bottom[0] > 0 else math.nan
    return estimate_, (float(low), float(high)), float(np.mean(bottom[1:] <= 0))


def _residual_variance(outcomes: np.ndarray) -> float:
    """Mean square of the run x start interaction (the episode-level noise); 0 when not estimable."""
    runs, starts = outcomes.shape
    if runs < 2 or starts < 2:
        return 0.0
    resid = outcomes - outcomes.mean(1, keepdims=True) - outcomes.mean(0, keepdims=True) + outcomes.mean()
    return float((resid ** 2).sum() / ((runs - 1) * (starts - 1)))


def _sample_variance(values: np.ndarray) -> float:
    return float(np.var(values, ddof=1)) if values.size > 1 else 0.0


def variance_components(outcomes: np.ndarray) -> tuple[float, float, float]:
    """Variances of the run effect, the start effect and the residual of one cell (two-way ANOVA without
    replication, method of moments, negative estimates set to 0)."""
    runs, starts = outcomes.shape
    resid = _residual_variance(outcomes)
    run_effect = max(0.0, _sample_variance(outcomes.mean(1)) - resid / starts)
    start_effect = max(0.0, _sample_variance(outcomes.mean(0)) - resid / runs)
    return run_effect, start_effect, resid


def intra_cluster_correlations(cells: Sequence[np.ndarray]) -> tuple[float, float]:
    """Share of the outcome variance due to runs and due to starts, pooling the components of the cells
    (the correlation of two episodes of one run, and of two runs' episodes from one start)."""
    run_effect, start_effect, resid = np.sum([variance_components(c) for c in cells], axis=0)
    total = run_effect + start_effect + resid
    return (float(run_effect / total), float(start_effect / total)) if total > 0 else (0.0, 0.0)


def clustered_variance(terms: Sequence[Term]) -> float:
    """Variance of the statistic by the method of moments under outcome = run effect + start effect (shared
    by the terms of a start key) + noise.

    The variance of each term's run means and of each start key's weighted start means both contain the
    episode noise; it is counted once by subtracting the residual mean square once.
    """
    total = 0.0
    for key, size in _groups(terms).items():
        members = [t for t in terms if t.starts == key]
        start_means = sum(t.weight * np.asarray(t.outcomes, dtype=float).mean(0) for t in members)
        total += _sample_variance(np.asarray(start_means)) / size
    for t in terms:
        runs, starts = t.outcomes.shape
        run_means = np.asarray(t.outcomes, dtype=float).mean(1)
        total += t.weight ** 2 * (_sample_variance(run_means) / runs - _residual_variance(t.outcomes) / (runs * starts))
    return max(0.0, total)


def binomial_variance(terms: Sequence[Term]) -> float:
    """Variance of the statistic if every episode were an independent trial."""
    return float(sum(t.weight ** 2 * np.var(t.outcomes) / t.outcomes.size for t in terms))


def design_effect(terms: Sequence[Term]) -> float:
    """How many times the clustered variance exceeds the binomial one (NaN when both rates are constant,
    where neither says anything); the effective number of episodes is the actual one divided by it."""
    binomial = binomial_variance(terms)
    return clustered_variance(terms) / binomial if binomial > 0 else math.nan


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a success rate; (0, 1) when there are no trials.

    Preferred to the normal approximation because it stays inside [0, 1] and keeps its coverage at the
    rates of 0 and 1 that small policy evaluations often give. It assumes independent episodes.
    """
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def detectable_difference(trials_per_arm: float, base_rate: float = 0.5) -> float:
    """Smallest difference of two success rates that a two-sided 5 % test detects with 80 % power, with
    `trials_per_arm` independent rollouts on each side (normal approximation, worst case at a base rate of
    0.5). With clustered rollouts pass the effective number, trials / design effect."""
    if trials_per_arm == 0:
        return 1.0
    return (Z_95 + Z_80_POWER) * math.sqrt(2 * base_rate * (1 - base_rate) / trials_per_arm)
