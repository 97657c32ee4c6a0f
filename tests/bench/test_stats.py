"""hodor_bench.stats on hand-made outcome matrices whose answers are known."""

import itertools

import numpy as np
import pytest

from hodor_bench.stats import (
    Term,
    cluster_bootstrap,
    design_effect,
    detectable_difference,
    estimate,
    intra_cluster_correlations,
    ratio_bootstrap,
    resampled_means,
    variance_components,
    wilson_interval,
)

HALF = np.array([1.0] * 10 + [0.0] * 10)
"""A rate of 0.5 over 20 starts."""


def test_wilson_interval_values():
    # Reference values of the Wilson score interval (z = 1.96).
    low, high = wilson_interval(8, 10)
    assert low == pytest.approx(0.4902, abs=1e-3) and high == pytest.approx(0.9433, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(0, 10)[1] == pytest.approx(0.2775, abs=1e-3)
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_detectable_difference_shrinks_with_rollouts():
    assert detectable_difference(40) == pytest.approx(0.313, abs=2e-3)
    assert detectable_difference(160) < detectable_difference(40) < detectable_difference(10)


def test_estimate_is_the_weighted_mean_of_the_cells():
    low, high = np.zeros((2, 10)), np.ones((2, 10))
    low[:, :3] = 1.0  # 0.3
    high[:, :3] = 0.0  # 0.7
    assert estimate([Term(low)]) == pytest.approx(0.3)
    assert estimate([Term(low, 0.5), Term(high, 0.5)]) == pytest.approx(0.5)
    assert estimate([Term(low, 1.0), Term(high, -1.0)]) == pytest.approx(-0.4)


@pytest.mark.parametrize("value", [0.0, 1.0])
def test_a_constant_rate_has_a_zero_width_interval(value):
    assert cluster_bootstrap([Term(np.full((3, 10), value))], resamples=500) == (value, value)


def test_the_bootstrap_is_deterministic_for_a_seed():
    outcomes = np.random.default_rng(1).integers(0, 2, (3, 20)).astype(float)
    first = cluster_bootstrap([Term(outcomes)], resamples=300, seed=7)
    assert first == cluster_bootstrap([Term(outcomes)], resamples=300, seed=7)
    assert first != cluster_bootstrap([Term(outcomes)], resamples=300, seed=8)
    assert first[0] < outcomes.mean() < first[1]


def test_perfectly_correlated_starts_widen_the_interval_beyond_the_binomial_one():
    # Each start succeeds for every run or for none: 200 rollouts carry the information of 20.
    outcomes = np.tile(HALF, (10, 1))
    low, high = cluster_bootstrap([Term(outcomes)])
    w_low, w_high = wilson_interval(100, 200)
    assert high - low > 2 * (w_high - w_low)
    assert design_effect([Term(outcomes)]) == pytest.approx(10 * 20 / 19)  # runs x (n / (n - 1))
    assert intra_cluster_correlations([outcomes]) == (0.0, pytest.approx(1.0))


def test_perfectly_correlated_runs_widen_the_interval_too():
    outcomes = np.repeat(np.array([[1.0], [1.0], [0.0], [0.0]]), 20, axis=1)  # a run succeeds always or never
    low, high = cluster_bootstrap([Term(outcomes)])
    w_low, w_high = wilson_interval(40, 80)
    assert high - low > 2 * (w_high - w_low)
    assert intra_cluster_correlations([outcomes]) == (pytest.approx(1.0), 0.0)


def test_independent_episodes_give_about_the_binomial_interval():
    outcomes = (np.random.default_rng(0).random((20, 50)) < 0.5).astype(float)
    low, high = cluster_bootstrap([Term(outcomes)])
    w_low, w_high = wilson_interval(int(outcomes.sum()), outcomes.size)
    # Conservative (the pigeonhole bootstrap counts episode noise up to 3 times), but not more than sqrt(3).
    assert 0.9 < (high - low) / (w_high - w_low) < 1.9
    assert design_effect([Term(outcomes)]) == pytest.approx(1.0, abs=0.3)


def test_a_paired_difference_resamples_the_shared_starts_jointly():
    a = np.tile(HALF, (3, 1))
    b = np.tile(HALF, (3, 1))
    paired = [Term(a, 1.0, "starts"), Term(b, -1.0, "starts")]
    unpaired = [Term(a, 1.0, "starts of a"), Term(b, -1.0, "starts of b")]
    assert estimate(paired) == 0.0 and cluster_bootstrap(paired) == (0.0, 0.0)
    assert design_effect(paired) == 0.0
    low, high = cluster_bootstrap(unpaired)
    assert low < -0.2 and high > 0.2


def test_variance_components_of_an_additive_matrix():
    runs, starts = np.array([0.0, 0.2, 0.4]), np.array([0.0, 0.1, 0.5, 0.3])
    outcomes = runs[:, None] + starts[None, :]
    run_var, start_var, resid = variance_components(outcomes)
    assert resid == pytest.approx(0.0, abs=1e-12)
    assert run_var == pytest.approx(np.var(runs, ddof=1)) and start_var == pytest.approx(np.var(starts, ddof=1))


def test_terms_sharing_starts_must_have_the_same_number():
    with pytest.raises(ValueError, match="different numbers of starts"):
        cluster_bootstrap([Term(np.ones((2, 5)), starts="s"), Term(np.ones((2, 6)), starts="s")])


def _enumerated_ratio_draws(rep, low, high):
    """Every draw of two starts with replacement (one run per cell, so only starts vary), with its probability,
    and the gap closure it gives: the exact bootstrap distribution, by enumeration."""
    draws = []
    for counts, p in (((2, 0), 0.25), ((1, 1), 0.5), ((0, 2), 0.25)):
        w = np.array(counts) / 2
        num, den = w @ rep - w @ low, w @ high - w @ low
        draws.append((p, num / den if den > 0 else (np.inf if num >= 0 else -np.inf)))
    return draws


@pytest.mark.parametrize("rep,low,high", [
    ([1.0, 0.0], [0.0, 0.0], [1.0, 1.0]),  # closure 1 on the first start, 0 on the second
    ([1.0, 1.0], [0.0, 0.0], [1.0, 0.0]),  # the second start alone puts the oracle at the blind rate: undefined
])
def test_the_ratio_bootstrap_matches_the_enumerated_bootstrap(rep, low, high):
    terms = [Term(np.array([rep]), starts="s"), Term(np.array([low]), starts="s"), Term(np.array([high]), starts="s")]
    estimate_, (lo, hi), undefined = ratio_bootstrap(terms, [1, -1, 0], [0, -1, 1], resamples=4000, seed=3)
    rep, low, high = map(np.mean, (rep, low, high))
    assert estimate_ == pytest.approx((rep - low) / (high - low))
    draws = _enumerated_ratio_draws(*(np.array(t.outcomes[0]) for t in terms))
    # Every outcome of the enumeration has probability >= 0.25, so the 2.5 % and 97.5 % quantiles of 4000
    # resamples are the smallest and largest ratios the enumeration can give.
    assert (lo, hi) == (min(r for _, r in draws), max(r for _, r in draws))
    exact_undefined = sum(p for p, r in draws if not np.isfinite(r))
    assert undefined == pytest.approx(exact_undefined, abs=0.03)


def test_the_two_level_bootstrap_matches_the_enumerated_bootstrap():
    """Runs and starts each drawn with replacement: the distribution of a cell's resampled mean, enumerated over
    every draw of a 2 x 3 matrix's runs and starts, against `resampled_means` (its mean, variance and support)."""
    outcomes = np.array([[1.0, 0.0, 1.0], [1.0, 1.0, 0.0]])  # (runs, starts)

    def draws(n):  # every multiset of n of n items: its counts and probability
        for picks in itertools.product(range(n), repeat=n):
            yield np.bincount(picks, minlength=n), 1 / n**n

    exact = {}
    for runs, p in draws(2):
        for starts, q in draws(3):
            mean = round(float(runs @ outcomes @ starts / 6), 9)
            exact[mean] = exact.get(mean, 0.0) + p * q
    values, probs = np.array(list(exact)), np.array(list(exact.values()))
    boot = resampled_means([Term(outcomes)], resamples=40_000, seed=5)[:, 0]
    assert set(np.round(boot, 9)) <= set(values)
    assert boot.mean() == pytest.approx(values @ probs, abs=0.005)
    assert boot.var() == pytest.approx(((values - values @ probs) ** 2) @ probs, rel=0.03)
