"""The bench's report: results.json, results.md and success_vs_demos.png.

The headline is each run's final checkpoint (with its EMA weights where training keeps an average), the one
a user of the recipe would deploy: a checkpoint chosen as the best on the very rollouts it is then reported
on is a maximum over noise, biased upward, and more so for the representations whose training curves swing
most. How much the choice of checkpoint would matter is
reported instead, as each representation's checkpoint-to-checkpoint swing.

Intervals come from a bootstrap over the two clusters of the design, training runs and evaluation starts
(hodor_bench.stats.cluster_bootstrap), not from binomial counts: all policies of a task and scene are
evaluated from the same starts, and episodes of one run or one start are correlated. The same starts make
the comparisons of `hodor` with its baselines paired: each resample draws a start for both sides. The power
statement uses the design effect estimated from the data (the correlation within runs and within starts);
the binomial `detectable_difference` is kept only as the reference that ignores it.
"""

from __future__ import annotations

import json
import math
import shlex
from collections import defaultdict
from pathlib import Path

import numpy as np
from hodor_schemas.files import atomic_path, write_text_atomic

from .outcomes import Cell, collect, swing, terms
from .representations import REPRESENTATIONS
from .stats import (
    Term,
    cluster_bootstrap,
    design_effect,
    detectable_difference,
    estimate,
    intra_cluster_correlations,
    ratio_bootstrap,
    wilson_interval,
)

BOOTSTRAP = {"resamples": 2000, "seed": 0, "level": 0.95}
"""Fixed, so that the same evaluations always give the same report."""

BASELINES = ("scene-only", "no-parts", "no-task-conditioning", "state-only", "oracle")
"""What `hodor` is compared with, in this order, where the bench has it."""

LOW, HIGH = "state-only", "oracle"
"""The brackets of a gap closure, (rep - LOW) / (HIGH - LOW): blind, and handed the privileged state (the
furniture's offset and the target relative to the hand)."""

POOLED = "all"
"""The `task` of the comparisons pooled over tasks."""


def _number(value: float) -> float | None:
    """NaN (not estimable) and infinity (not bounded) as JSON null."""
    return None if value is None or not math.isfinite(value) else float(value)


def _rate(parts: list[Term]) -> dict:
    return {"rate": estimate(parts), "ci95": list(cluster_bootstrap(parts, **BOOTSTRAP))}


def _row(key: tuple, cell: Cell) -> dict:
    task, rep, demos, scene = key
    outcomes = cell.outcomes
    successes, trials = int(outcomes.sum()), int(outcomes.size)
    return {
        "task": task, "representation": rep, "demos": demos, "scene": scene,
        "final": {"successes": successes, "trials": trials, **_rate([Term(outcomes)]),
                  "binomial_ci95": list(wilson_interval(successes, trials))},
        "per_seed": [{"seed": seed, "final": float(row.mean()), "by_checkpoint": rates, "checkpoint_swing": swing(rates)}
                     for seed, row, rates in zip(cell.seeds, cell.rows, cell.by_checkpoint)],
    }


def aggregate(profile, evals: list[dict]) -> dict:
    cells = collect(evals, profile.scenes)
    return {
        "profile": profile.name,
        "headline": "final",
        "bootstrap": {**BOOTSTRAP, "clusters": "training runs x evaluation starts (starts shared within a task and scene)"},
        "rows": [_row(key, cell) for key, cell in cells.items()],
        "pooled": _pooled(cells),
        "comparisons": _comparisons(cells, profile),
        "gap_closures": _gap_closures(cells, profile),
        "stability": _stability(cells),
        "power": _power(cells, profile),
    }


def _pooled(cells: dict[tuple, Cell]) -> list[dict]:
    """Each representation's final-checkpoint rate per task and scene, the mean over demonstration counts."""
    groups: dict[tuple, list[tuple]] = defaultdict(list)
    for key in cells:
        groups[(key[0], key[1], key[3])].append(key)
    return [{"task": t, "representation": r, "scene": sc, "demos": [k[2] for k in keys],
             **_rate(terms(cells, keys, 1 / len(keys)))} for (t, r, sc), keys in groups.items()]


def _comparisons(cells: dict[tuple, Cell], profile) -> list[dict]:
    """hodor minus each baseline per task and scene and, with several tasks, pooled over tasks; always pooled
    over demonstration counts, on the (task, demos) cells both have; equal weight per cell."""
    present = {key[1] for key in cells}
    return [_comparison(cells, task, scene, baseline, pairs)
            for baseline in BASELINES if "hodor" in present and baseline in present
            for scene in profile.scenes for task, pairs in _pooling(cells, profile, scene, ("hodor", baseline))]


def _pooling(cells: dict[tuple, Cell], profile, scene: str, reps: tuple[str, ...]) -> list[tuple[str, list[tuple]]]:
    """(task, its (task, demos) pairs) for each task on which every one of `reps` has cells in `scene`, then, with
    several such tasks, (POOLED, all of those pairs)."""
    pairs = [(t, n) for t in profile.tasks for n in profile.demo_counts if all((t, r, n, scene) in cells for r in reps)]
    tasks = list(dict.fromkeys(t for t, _ in pairs))
    return [(task, [(t, n) for t, n in pairs if task in (t, POOLED)]) for task in tasks + [POOLED] * (len(tasks) > 1)]


def _comparison(cells: dict[tuple, Cell], task: str, scene: str, baseline: str, pairs: list[tuple]) -> dict:
    weight = 1 / len(pairs)
    parts = (terms(cells, [(t, "hodor", n, scene) for t, n in pairs], weight)
             + terms(cells, [(t, baseline, n, scene) for t, n in pairs], -weight))
    rollouts = sum(cells[(t, "hodor", n, scene)].outcomes.size for t, n in pairs)
    deff = design_effect(parts)
    return {
        "task": task, "scene": scene, "a": "hodor", "b": baseline,
        "tasks": sorted({t for t, _ in pairs}), "demos": sorted({n for _, n in pairs}),
        "difference": estimate(parts), "ci": list(cluster_bootstrap(parts, **BOOTSTRAP)),
        "rollouts_per_arm": rollouts, "design_effect": _number(deff),
        # The binomial worst case (base rate 0.5) with the rollouts deflated to their effective number.
        "detectable_difference": _number(detectable_difference(rollouts) * math.sqrt(deff)),
        "gap_closure": {rep: _gap_closure(cells, rep, scene, pairs) for rep in ("hodor", baseline) if rep not in (LOW, HIGH)},
    }


def _gap_closure(cells: dict[tuple, Cell], rep: str, scene: str, pairs: list[tuple]) -> dict | None:
    """(rep - state-only) / (oracle - state-only) over the (task, demos) `pairs`, equal weight per cell, with its
    bootstrap interval: 0 is the blind policy, 1 the one handed the answer. None where a bracket is missing."""
    if not all((t, r, n, scene) in cells for t, n in pairs for r in (rep, LOW, HIGH)):
        return None
    k, w = len(pairs), 1 / len(pairs)
    parts = [term for r in (rep, LOW, HIGH) for term in terms(cells, [(t, r, n, scene) for t, n in pairs], w)]
    numerator = [w] * k + [-w] * k + [0.0] * k  # rep - state-only
    denominator = [0.0] * k + [-w] * k + [w] * k  # oracle - state-only
    value, (low, high), undefined = ratio_bootstrap(parts, numerator, denominator, **BOOTSTRAP)
    return {"estimate": _number(value), "ci": [_number(low), _number(high)], "undefined_share": undefined}


def _gap_closures(cells: dict[tuple, Cell], profile) -> list[dict]:
    """Every representation's gap closure per task and scene and, with several tasks, pooled over tasks;
    pooled over demonstration counts, on the (task, demos) cells where the brackets were run."""
    present = {key[1] for key in cells}
    return [{"task": task, "scene": scene, "representation": rep, "demos": sorted({n for _, n in pairs}),
             **_gap_closure(cells, rep, scene, pairs)}
            for rep in REPRESENTATIONS if rep in present and rep not in (LOW, HIGH)
            for scene in profile.scenes for task, pairs in _pooling(cells, profile, scene, (rep, LOW, HIGH))]


def _stability(cells: dict[tuple, Cell]) -> list[dict]:
    """Mean checkpoint-to-checkpoint swing of the runs of each representation and scene."""
    swings: dict[tuple, list[float]] = defaultdict(list)
    for (_, rep, _, scene), cell in cells.items():
        swings[(rep, scene)] += [s for s in map(swing, cell.by_checkpoint) if s is not None]
    return [{"representation": rep, "scene": scene, "runs": len(values),
             "checkpoint_swing": float(np.mean(values)) if values else None} for (rep, scene), values in swings.items()]


def _power(cells: dict[tuple, Cell], profile) -> dict:
    """The correlation of episodes within a run and within a start, per scene, and the design effect it
    gives a cell's rate; the differences the comparisons detect are in each comparison."""
    runs, starts = len(profile.seeds), profile.rollouts
    per_scene = []
    for scene in profile.scenes:
        icc_runs, icc_starts = intra_cluster_correlations([c.outcomes for k, c in cells.items() if k[3] == scene])
        deff = 1 + (starts - 1) * icc_runs + (runs - 1) * icc_starts
        per_scene.append({"scene": scene, "icc_runs": icc_runs, "icc_starts": icc_starts, "design_effect": deff,
                          "effective_rollouts_per_cell": runs * starts / deff})
    return {
        "rollouts_per_cell": runs * starts,
        "per_scene": per_scene,
        "binomial_detectable_difference": {
            "per_cell": detectable_difference(runs * starts),
            "pooled_over_demo_counts": detectable_difference(runs * starts * len(profile.demo_counts)),
            "note": "if every rollout were independent (it is not: see per_scene and the comparisons)",
        },
        "note": "detectable_difference: smallest difference found with 80% power by a two-sided 5% test",
    }


def _fmt(cell: dict) -> str:
    low, high = cell["ci95"]
    return f"{cell['rate']:.2f} [{low:.2f}, {high:.2f}]"


def _opt(value: float | None, spec: str = ".2f") -> str:
    return "n/a" if value is None else format(value, spec)


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|---" * len(header) + "|", *("| " + " | ".join(r) + " |" for r in rows), ""]


def _representations(results: dict) -> list[str]:
    present = {row["representation"] for row in results["rows"]}
    return [rep for rep in REPRESENTATIONS if rep in present]


def markdown(results: dict, profile, timings: dict, command: str) -> str:
    reps, boot, power = _representations(results), results["bootstrap"], results["power"]
    lines = [
        f"# Franka Kitchen bench, profile `{profile.name}`", "",
        f"Command: `{command}`", "",
        f"Success rate of the final checkpoint, {len(profile.seeds)} training seeds x {profile.rollouts} evaluation "
        f"starts per cell (seeds {profile.eval_seed} on), with 95 % intervals from a bootstrap over training runs and starts ({boot['resamples']} "
        f"resamples, seed {boot['seed']}). No checkpoint is chosen on these rollouts; the swing between "
        "checkpoints is under Stability.", "",
    ]
    by_key = {(r["task"], r["representation"], r["demos"], r["scene"]): r for r in results["rows"]}
    columns = [(sc, n) for sc in profile.scenes for n in profile.demo_counts]
    for task in profile.tasks:
        lines += [f"## {task}", ""]
        if profile.action_space_of(task) == "ee":
            lines += ["Recorded, trained and evaluated in end-effector actions (`hodor sim record --action-space ee`).", ""]
        lines += _table(["representation", *(f"{n} demos, {sc}" for sc, n in columns)],
                        [[rep, *(_fmt(by_key[(task, rep, n, sc)]["final"]) for sc, n in columns)] for rep in reps])
        pooled = {(p["representation"], p["scene"]): p for p in results["pooled"] if p["task"] == task}
        lines += ["Mean over demonstration counts:", ""]
        lines += _table(["representation", *profile.scenes], [[rep, *(_fmt(pooled[(rep, sc)]) for sc in profile.scenes)] for rep in reps])
    lines += ["## hodor against its baselines", "",
              "Paired differences in success rate (hodor minus baseline) on the same starts, the mean over "
              f"demonstration counts ({', '.join(map(str, profile.demo_counts))}); task `{POOLED}`, with several tasks, "
              "is the mean over tasks as well. Design effect: the variance of the difference over that of independent rollouts; "
              "detectable: the difference found with 80 % power at that design effect.", ""]
    lines += _table(["task", "scene", "baseline", "difference [95 %]", "design effect", "detectable"],
                    [[c["task"], c["scene"], c["b"], f"{c['difference']:+.2f} [{c['ci'][0]:+.2f}, {c['ci'][1]:+.2f}]",
                      _opt(c["design_effect"], ".1f"), _opt(c["detectable_difference"])] for c in results["comparisons"]])
    if results["gap_closures"]:
        lines += ["## Gap closure", "",
                  f"(rep - {LOW}) / ({HIGH} - {LOW}) on the same starts: 0 sees nothing the blind policy does not, 1 does "
                  "as well as the policy handed the privileged state (the furniture's offset and the target relative to "
                  "the hand). The mean over demonstration counts (and, for task "
                  f"`{POOLED}`, over tasks) of each bracket enters the ratio; 95 % bootstrap interval, unbounded (n/a) "
                  "where resamples put the oracle at or below the blind policy.", ""]
        lines += _table(["task", "scene", "representation", "gap closure [95 %]", "undefined resamples"],
                        [[g["task"], g["scene"], g["representation"],
                          f"{_opt(g['estimate'], '+.2f')} [{_opt(g['ci'][0], '+.2f')}, {_opt(g['ci'][1], '+.2f')}]",
                          f"{g['undefined_share']:.0%}"] for g in results["gap_closures"]])
    swings = {(s["representation"], s["scene"]): s["checkpoint_swing"] for s in results["stability"]}
    lines += ["## Stability", "", "Mean absolute change of a run's success rate from one checkpoint to the next "
              "(a diagnostic of how much a best-checkpoint number would owe to the choice):", ""]
    lines += _table(["representation", *profile.scenes], [[rep, *(_opt(swings.get((rep, sc))) for sc in profile.scenes)] for rep in reps])
    binomial = power["binomial_detectable_difference"]
    lines += ["## Power", "",
              "Correlation of two rollouts of one run (runs) and of two runs from one start (starts), and the design "
              "effect they give a cell's rate:", ""]
    lines += _table(["scene", "runs", "starts", "design effect", "effective rollouts per cell"],
                    [[p["scene"], f"{p['icc_runs']:.2f}", f"{p['icc_starts']:.2f}", f"{p['design_effect']:.1f}",
                      f"{p['effective_rollouts_per_cell']:.0f} of {power['rollouts_per_cell']}"] for p in power["per_scene"]])
    lines += [f"Counted as independent, {power['rollouts_per_cell']} rollouts per cell would detect {binomial['per_cell']:.2f} "
              f"and the mean over demonstration counts {binomial['pooled_over_demo_counts']:.2f}; the column `detectable` of "
              "the comparisons above says what this design detects.", ""]
    lines += ["## Time per stage", "",
              "`train` and `eval` add up the seconds of every job (each on one core); `train+eval wall` is the "
              "elapsed time of that stage with the profile's parallel workers.", ""]
    lines += _table(["stage", "seconds"], [[k, f"{v:.0f}"] for k, v in timings.items()])
    return "\n".join(lines)


def plot(results: dict, profile, path: Path) -> None:
    """Final-checkpoint success against demonstrations per task, one line per representation with its
    bootstrap band, one panel per scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks, scenes = profile.tasks, profile.scenes
    fig, axes = plt.subplots(len(tasks), len(scenes), figsize=(4.2 * len(scenes), 3.4 * len(tasks)), squeeze=False, sharey=True)
    by_key = {(r["task"], r["representation"], r["demos"], r["scene"]): r for r in results["rows"]}
    for i, task in enumerate(tasks):
        for j, scene in enumerate(scenes):
            ax = axes[i][j]
            for rep in _representations(results):
                cells = [by_key[(task, rep, n, scene)]["final"] for n in profile.demo_counts]
                line, = ax.plot(profile.demo_counts, [c["rate"] for c in cells], marker="o", label=rep)
                ax.fill_between(profile.demo_counts, [c["ci95"][0] for c in cells], [c["ci95"][1] for c in cells],
                                color=line.get_color(), alpha=0.15)
            ax.set_title(f"{task}: {'in distribution' if scene == 'ind' else scene}")
            ax.set_xlabel("demonstrations")
            ax.set_xticks(profile.demo_counts)
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
        axes[i][0].set_ylabel("success rate (final checkpoint)")
    # One legend under the panels, where it covers no line or band.
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def summary_lines(results: dict) -> list[str]:
    """One line per task, scene and representation: the final checkpoints' rate, the mean over demonstration
    counts, with its bootstrap interval (what `hodor bench kitchen` prints when it is done)."""
    return [f"{row['task']} {row['scene']:>22}  {row['representation']:<22} {row['rate']:.2f} "
            f"[{row['ci95'][0]:.2f}, {row['ci95'][1]:.2f}]" for row in results["pooled"]]


def write_report(profile, evals: list[dict], out: Path, timings: dict, command: str | None = None) -> dict:
    """results.json, results.md and success_vs_demos.png of `evals` in `out`; `command`: what made them (default:
    the bench command of `profile`, its tasks named, since `--tasks` may have narrowed it)."""
    if command is None:
        command = f"hodor bench kitchen --profile {profile.name} --tasks {shlex.quote(','.join(profile.tasks))} --out {out}"
    results = {**aggregate(profile, evals), "timings_s": timings, "command": command, "profile_settings": _profile_dict(profile)}
    write_text_atomic(out / "results.json", json.dumps(results, indent=1, allow_nan=False))
    write_text_atomic(out / "results.md", markdown(results, profile, timings, command))
    plot(results, profile, out / "success_vs_demos.png")
    return results


def _profile_dict(profile) -> dict:
    from dataclasses import asdict

    return {**asdict(profile), "checkpoint_steps": {task: profile.checkpoint_steps(task) for task in profile.tasks}}
