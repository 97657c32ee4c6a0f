"""report.aggregate, markdown and plot on hand-made evaluation JSONs."""

import random
from types import SimpleNamespace

import numpy as np
import pytest
from hodor_schemas import HodorError

from hodor_sim.report import aggregate, markdown, plot

STARTS = list(range(100_000, 100_010))
HALF = [1] * 5 + [0] * 5


def profile(**changes):
    base = dict(name="hand", tasks=("slide cabinet",), demo_counts=(5,), seeds=(0, 1), rollouts=len(STARTS), scenes=("ind",))
    return SimpleNamespace(**{**base, **changes})


def result(outcomes, order=None):
    episodes = [{"seed": s, "success": bool(o), "steps": 10} for s, o in zip(STARTS, outcomes)]
    if order is not None:  # the file's episode order must not matter, only their seeds
        random.Random(order).shuffle(episodes)
    return {"episodes": len(outcomes), "successes": sum(outcomes), "success_rate": sum(outcomes) / len(outcomes),
            "per_episode": episodes}


def evaluation(rep, outcomes, task="slide cabinet", demos=5, seed=0, earlier=(), scenes=("ind",), order=None):
    """One run's JSON; `outcomes` at step 1000, `earlier` the outcomes of steps 200, 400, ... before it."""
    steps = [str(200 * (i + 1)) for i in range(len(earlier))] + ["1000"]
    checkpoints = {step: {sc: result(o, order) for sc in scenes} for step, o in zip(steps, [*earlier, outcomes])}
    return {"run": {"task": task, "representation": rep, "demos": demos, "seed": seed}, "checkpoints": checkpoints}


def row(results, rep, demos=5, scene="ind"):
    return next(r for r in results["rows"] if (r["representation"], r["demos"], r["scene"]) == (rep, demos, scene))


def comparison(results, b, task="slide cabinet", scene="ind"):
    return next(c for c in results["comparisons"] if (c["b"], c["task"], c["scene"]) == (b, task, scene))


def test_the_headline_is_the_final_checkpoint_by_step_number():
    # Step 800 sorts after 1000 as a string; it also has every success, and it ties with 200 in count.
    results = aggregate(profile(seeds=(0,)), [evaluation("hodor", [0] * 10, earlier=([1] * 10, [1] * 10, [1] * 10, [1] * 10))])
    assert results["headline"] == "final"
    final = row(results, "hodor")["final"]
    assert (final["successes"], final["trials"], final["rate"]) == (0, 10, 0.0) and final["ci95"] == [0.0, 0.0]
    assert "best" not in row(results, "hodor") and "best" not in results
    assert row(results, "hodor")["per_seed"][0]["by_checkpoint"] == {"200": 1.0, "400": 1.0, "600": 1.0, "800": 1.0, "1000": 0.0}


def test_ties_at_the_final_checkpoint_take_its_own_episodes():
    # Two checkpoints with the same count but different starts: the last one's starts are the ones compared.
    evals = [evaluation("hodor", HALF, earlier=(HALF[::-1],)), evaluation("scene-only", HALF)]
    results = aggregate(profile(seeds=(0,)), evals)
    assert comparison(results, "scene-only")["ci"] == [0.0, 0.0]


def test_pooling_over_demonstration_counts_and_the_checkpoint_swing():
    evals = [evaluation("hodor", [1] * 2 + [0] * 8, demos=5, earlier=([0] * 10, [1] * 5 + [0] * 5)),
             evaluation("hodor", [1] * 6 + [0] * 4, demos=20, earlier=([1] * 6 + [0] * 4, [1] * 6 + [0] * 4))]
    results = aggregate(profile(demo_counts=(5, 20), seeds=(0,)), evals)
    (pooled,) = results["pooled"]
    assert pooled["demos"] == [5, 20] and pooled["rate"] == pytest.approx(0.4)
    assert pooled["ci95"][0] <= 0.4 <= pooled["ci95"][1]
    assert row(results, "hodor", demos=5)["per_seed"][0]["checkpoint_swing"] == pytest.approx((0.5 + 0.3) / 2)
    (stability,) = results["stability"]
    assert stability["checkpoint_swing"] == pytest.approx(((0.5 + 0.3) / 2 + 0.0) / 2) and stability["runs"] == 2


def test_comparisons_have_hodor_minus_the_baseline_per_task_and_pooled():
    prof = profile(tasks=("slide cabinet", "microwave"), demo_counts=(5, 20))
    evals = [evaluation(rep, outcomes, task=task, demos=n, seed=s)
             for task in prof.tasks for n in prof.demo_counts for s in prof.seeds
             for rep, outcomes in (("hodor", [1] * 8 + [0] * 2), ("scene-only", [1] * 3 + [0] * 7),
                                   ("state-only", [1] * 9 + [0] * 1))]
    results = aggregate(prof, evals)
    assert {c["b"] for c in results["comparisons"]} == {"scene-only", "state-only"}  # only what the bench has
    assert {c["task"] for c in results["comparisons"]} == {"slide cabinet", "microwave", "all"}
    worse = comparison(results, "scene-only", task="all")
    assert worse["a"] == "hodor" and worse["difference"] == pytest.approx(0.5) and worse["ci"][0] > 0
    assert worse["tasks"] == ["microwave", "slide cabinet"] and worse["demos"] == [5, 20] and worse["rollouts_per_arm"] == 80
    better = comparison(results, "state-only", task="microwave")
    assert better["difference"] == pytest.approx(-0.1) and better["ci"][1] <= 0


def test_comparisons_pair_the_same_starts_whatever_the_episode_order():
    evals = [evaluation("hodor", HALF, seed=s, order=s) for s in (0, 1)]
    same = [evaluation("no-parts", HALF, seed=s, order=10 + s) for s in (0, 1)]
    other = [evaluation("scene-only", HALF[::-1], seed=s) for s in (0, 1)]  # the same rate from the other starts
    results = aggregate(profile(), evals + same + other)
    assert {c["task"] for c in results["comparisons"]} == {"slide cabinet"}  # one task: nothing to pool over
    paired = comparison(results, "no-parts")
    assert paired["difference"] == 0.0 and paired["ci"] == [0.0, 0.0] and paired["design_effect"] == 0.0
    assert row(results, "hodor")["final"]["ci95"][1] - row(results, "hodor")["final"]["ci95"][0] > 0.3
    crossed = comparison(results, "scene-only")
    assert crossed["difference"] == 0.0 and crossed["ci"][0] < -0.3 and crossed["ci"][1] > 0.3
    assert crossed["design_effect"] > 1.5  # the starts decide everything: 40 rollouts are worth about 10
    assert crossed["detectable_difference"] > results["power"]["binomial_detectable_difference"]["per_cell"]


def test_power_estimates_the_correlation_within_starts():
    evals = [evaluation(rep, HALF, seed=s) for rep in ("hodor", "scene-only") for s in (0, 1)]
    (scene,) = aggregate(profile(), evals)["power"]["per_scene"]
    assert scene["icc_starts"] == pytest.approx(1.0) and scene["icc_runs"] == 0.0
    assert scene["design_effect"] == pytest.approx(2.0) and scene["effective_rollouts_per_cell"] == pytest.approx(10.0)


def test_evaluations_from_different_starts_are_refused():
    stale = evaluation("scene-only", HALF)
    stale["checkpoints"]["1000"]["ind"]["per_episode"][0]["seed"] = 7
    with pytest.raises(HodorError, match="same starts"):
        aggregate(profile(seeds=(0,)), [evaluation("hodor", HALF), stale])


def test_markdown_and_plot_show_the_final_checkpoint_and_the_comparisons(tmp_path):
    prof = profile(scenes=("ind", "recolored"))
    rng = np.random.default_rng(0)
    evals = [evaluation(rep, list(rng.integers(0, 2, 10)), seed=s, earlier=(HALF,), scenes=prof.scenes)
             for rep in ("hodor", "no-parts", "scene-only", "no-task-conditioning") for s in prof.seeds]
    results = aggregate(prof, evals)
    text = markdown(results, prof, {"train": 1.0}, "hodor bench kitchen")
    assert "final checkpoint" in text and "best checkpoint" not in text
    assert "## hodor against its baselines" in text and "| slide cabinet | recolored | no-task-conditioning |" in text
    plot(results, prof, tmp_path / "plot.png")
    assert (tmp_path / "plot.png").stat().st_size > 0
