"""report.aggregate, markdown and plot on hand-made evaluation JSONs."""

import json
import random
from dataclasses import asdict
from types import SimpleNamespace

import numpy as np
import pytest
from hodor_schemas import HodorError

from hodor_bench.bench import Run
from hodor_bench.evaluate import EpisodeResult, EvalResult
from hodor_bench.report import aggregate, markdown, plot, summary_lines

STARTS = list(range(100_000, 100_010))
HALF = [1] * 5 + [0] * 5


def profile(**changes):
    base = dict(name="hand", tasks=("slide cabinet",), demo_counts=(5,), seeds=(0, 1), rollouts=len(STARTS), eval_seed=STARTS[0],
                scenes=("ind",), action_space_of=lambda task: "joint")
    return SimpleNamespace(**{**base, **changes})


def result(outcomes, task, scene, order=None):
    episodes = [EpisodeResult(seed=s, success=bool(o), steps=10) for s, o in zip(STARTS, outcomes)]
    if order is not None:  # the file's episode order must not matter, only their seeds
        random.Random(order).shuffle(episodes)
    successes = int(sum(outcomes))
    return EvalResult(task=task, scene=scene, layout="fixed", layout_range=0.1, seed=STARTS[0], episodes=len(outcomes),
                      successes=successes, success_rate=successes / len(outcomes), max_steps=114,
                      per_episode=episodes).as_dict()


def evaluation(rep, outcomes, task="slide cabinet", demos=5, seed=0, earlier=(), scenes=("ind",), order=None):
    """One run's JSON as bench.eval_job writes it; `outcomes` at step 1000, `earlier` the outcomes of steps
    200, 400, ... before it."""
    steps = [str(200 * (i + 1)) for i in range(len(earlier))] + ["1000"]
    checkpoints = {step: {sc: result(o, task, sc, order) for sc in scenes} for step, o in zip(steps, [*earlier, outcomes])}
    return json.loads(json.dumps({"run": asdict(Run(task, rep, demos, seed)), "checkpoints": checkpoints}))


def hits(successes):
    """Outcomes over STARTS: success from the starts at these indices."""
    return [int(i in successes) for i in range(len(STARTS))]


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


def test_each_seed_has_its_own_final_rate_and_swing_and_the_cell_pools_their_episodes():
    # Seed 0 is best at steps 200 and 400 (a tie, 0.6), seed 1 at step 400; both report step 1000.
    evals = [evaluation("hodor", hits(range(3)), seed=0, earlier=(hits(range(6)), hits(range(4, 10)))),
             evaluation("hodor", hits(range(7)), seed=1, earlier=(hits(range(2)), hits(range(9))))]
    results = aggregate(profile(), evals)
    cell = row(results, "hodor")
    final = cell["final"]
    assert (final["successes"], final["trials"]) == (3 + 7, 20) and final["rate"] == pytest.approx(0.5)
    assert final["ci95"][0] <= 0.5 <= final["ci95"][1]
    per_seed = {s["seed"]: s for s in cell["per_seed"]}
    assert per_seed[0]["final"] == pytest.approx(0.3) and per_seed[1]["final"] == pytest.approx(0.7)
    assert per_seed[0]["by_checkpoint"] == {"200": 0.6, "400": 0.6, "1000": 0.3}
    assert per_seed[1]["by_checkpoint"] == {"200": 0.2, "400": 0.9, "1000": 0.7}
    # Mean absolute step-to-step change: |0.6 - 0.6| and |0.3 - 0.6|; |0.9 - 0.2| and |0.7 - 0.9|.
    assert per_seed[0]["checkpoint_swing"] == pytest.approx((0.0 + 0.3) / 2)
    assert per_seed[1]["checkpoint_swing"] == pytest.approx((0.7 + 0.2) / 2)
    (stability,) = results["stability"]
    assert stability["runs"] == 2 and stability["checkpoint_swing"] == pytest.approx((0.15 + 0.45) / 2)


def test_pooling_over_demonstration_counts_weighs_each_count_equally():
    # Two runs at 5 demos (0.2 and 0.4: 0.3), one at 20 (0.9). Per count: (0.3 + 0.9) / 2 = 0.6, where
    # pooling the 30 episodes would give 15 / 30 = 0.5. A second task has its own pooled rate.
    evals = [evaluation("hodor", hits(range(2)), demos=5, seed=0), evaluation("hodor", hits(range(4)), demos=5, seed=1),
             evaluation("hodor", hits(range(9)), demos=20, seed=0),
             evaluation("hodor", hits(range(1)), task="microwave", demos=5, seed=0),
             evaluation("hodor", hits(range(5)), task="microwave", demos=20, seed=0)]
    results = aggregate(profile(tasks=("slide cabinet", "microwave"), demo_counts=(5, 20)), evals)
    pooled = {p["task"]: p for p in results["pooled"]}
    assert pooled.keys() == {"slide cabinet", "microwave"}
    assert pooled["slide cabinet"]["demos"] == [5, 20] and pooled["slide cabinet"]["rate"] == pytest.approx(0.6)
    assert pooled["microwave"]["rate"] == pytest.approx((0.1 + 0.5) / 2)
    for p in pooled.values():
        assert p["ci95"][0] <= p["rate"] <= p["ci95"][1]


def test_comparisons_pool_the_cells_both_representations_have_with_equal_weight():
    # hodor has all four (task, demos) cells; the baseline lacks (microwave, 20), so that cell is left out.
    # On microwave at 5 demos both succeed 6 times in 10, from different starts: a tie.
    rates = {("slide cabinet", 5): (hits(range(8)), hits(range(3))), ("slide cabinet", 20): (hits(range(9)), hits(range(8))),
             ("microwave", 5): (hits(range(6)), hits(range(4, 10))), ("microwave", 20): (hits(range(7)), None)}
    evals = []
    for (task, demos), (hodor, baseline) in rates.items():
        evals.append(evaluation("hodor", hodor, task=task, demos=demos))
        if baseline is not None:
            evals.append(evaluation("scene-only", baseline, task=task, demos=demos))
    results = aggregate(profile(tasks=("slide cabinet", "microwave"), demo_counts=(5, 20), seeds=(0,)), evals)
    slide, microwave, pooled = (comparison(results, "scene-only", task=t) for t in ("slide cabinet", "microwave", "all"))
    assert slide["difference"] == pytest.approx(((0.8 - 0.3) + (0.9 - 0.8)) / 2) and slide["demos"] == [5, 20]
    assert microwave["difference"] == 0.0 and microwave["demos"] == [5] and microwave["rollouts_per_arm"] == 10
    assert microwave["ci"][0] < 0.0 < microwave["ci"][1]  # a tie from different starts is no evidence either way
    # Equal weight per (task, demos) cell, not per task (that would be (0.3 + 0.0) / 2).
    assert pooled["difference"] == pytest.approx((0.5 + 0.1 + 0.0) / 3)
    assert pooled["tasks"] == ["microwave", "slide cabinet"] and pooled["demos"] == [5, 20] and pooled["rollouts_per_arm"] == 30
    for c in (slide, microwave, pooled):
        assert c["ci"][0] <= c["difference"] <= c["ci"][1]


def test_a_paired_difference_draws_the_same_starts_for_both_sides():
    # hodor succeeds from starts 0-5, the baseline from starts 0-2 only: +0.3. Every resample draws the same
    # starts for both, so no resample puts the baseline ahead; drawn independently, some would.
    evals = [evaluation("hodor", hits(range(6)), seed=s) for s in (0, 1)]
    evals += [evaluation("no-parts", hits(range(3)), seed=s) for s in (0, 1)]
    paired = comparison(aggregate(profile(), evals), "no-parts")
    assert paired["difference"] == pytest.approx(0.6 - 0.3) and paired["rollouts_per_arm"] == 20
    assert paired["ci"][0] >= 0.0 and paired["ci"][0] <= 0.3 <= paired["ci"][1]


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
    prof = profile(scenes=("ind", "recolored"), action_space_of=lambda task: "ee")
    rng = np.random.default_rng(0)
    evals = [evaluation(rep, list(rng.integers(0, 2, 10)), seed=s, earlier=(HALF,), scenes=prof.scenes)
             for rep in ("hodor", "no-parts", "scene-only", "no-task-conditioning") for s in prof.seeds]
    results = aggregate(prof, evals)
    text = markdown(results, prof, {"train": 1.0}, "hodor bench kitchen")
    assert "final checkpoint" in text and "best checkpoint" not in text
    assert "## slide cabinet\n\nRecorded, trained and evaluated in end-effector actions" in text
    assert "## hodor against its baselines" in text and "| slide cabinet | recolored | no-task-conditioning |" in text
    plot(results, prof, tmp_path / "plot.png")
    assert (tmp_path / "plot.png").stat().st_size > 0


def test_summary_lines_print_each_pooled_rate_with_its_interval():
    evals = [evaluation(rep, HALF, seed=s) for rep in ("hodor", "scene-only") for s in (0, 1)]
    results = aggregate(profile(), evals)
    lines = summary_lines(results)
    assert len(lines) == len(results["pooled"]) == 2
    hodor = next(line for line in lines if " hodor " in line)
    pooled = next(p for p in results["pooled"] if p["representation"] == "hodor")
    assert hodor.startswith("slide cabinet") and f"{pooled['rate']:.2f} [{pooled['ci95'][0]:.2f}, {pooled['ci95'][1]:.2f}]" in hodor


def test_gap_closure_places_each_representation_between_the_blind_policy_and_the_oracle():
    evals = [evaluation("state-only", hits({0, 1})), evaluation("oracle", hits(range(10))),
             evaluation("hodor", hits(range(6))), evaluation("scene-only", hits({0, 1, 2}))]
    results = aggregate(profile(seeds=(0,)), evals)
    closure = {g["representation"]: g for g in results["gap_closures"]}
    assert set(closure) == {"hodor", "scene-only"}
    assert closure["hodor"]["estimate"] == pytest.approx((0.6 - 0.2) / (1.0 - 0.2))
    assert closure["scene-only"]["estimate"] == pytest.approx((0.3 - 0.2) / (1.0 - 0.2))
    low, high = closure["hodor"]["ci"]
    assert low < closure["hodor"]["estimate"] < high
    # Each comparison carries the closures of both of its sides (a bracket's own closure is 0 or 1 by definition).
    assert comparison(results, "scene-only")["gap_closure"]["hodor"] == {k: closure["hodor"][k] for k in ("estimate", "ci", "undefined_share")}
    assert comparison(results, "scene-only")["gap_closure"]["scene-only"]["estimate"] == closure["scene-only"]["estimate"]
    assert set(comparison(results, "oracle")["gap_closure"]) == {"hodor"}
    text = markdown(results, profile(seeds=(0,)), {}, "cmd")
    assert "## Gap closure" in text and "10 evaluation starts per cell (seeds 100000 on)" in text


def test_gap_closure_is_absent_without_both_brackets():
    results = aggregate(profile(seeds=(0,)), [evaluation("state-only", hits({0})), evaluation("hodor", hits({0, 1}))])
    assert results["gap_closures"] == [] and comparison(results, "state-only")["gap_closure"] == {"hodor": None}


def test_the_report_names_the_command_that_made_it(tmp_path):
    """A bench narrowed by `--tasks` says so in its command; a caller that is not the bench gives its own."""
    from hodor_bench.bench import Profile
    from hodor_bench.report import write_report

    prof = Profile("hand", tasks=("microwave", "slide cabinet"), demo_counts=(5,), seeds=(0,), steps=1000, checkpoints=1,
                   rollouts=len(STARTS), scenes=("ind",), input_size=224, workers=1, representations=("hodor",))
    results = write_report(prof.only(("slide cabinet",)), [evaluation("hodor", HALF)], tmp_path, {})
    assert results["command"] == f"hodor bench kitchen --profile hand --tasks 'slide cabinet' --out {tmp_path}"
    assert json.loads((tmp_path / "results.json").read_text())["command"] == results["command"]
    assert f"Command: `{results['command']}`" in (tmp_path / "results.md").read_text()
    mine = write_report(prof.only(("slide cabinet",)), [evaluation("hodor", HALF)], tmp_path / "b", {}, "python report.py")
    assert mine["command"] == "python report.py"
