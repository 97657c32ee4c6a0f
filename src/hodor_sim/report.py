"""The bench's report: results.json, results.md and success_vs_demos.png.

For each (task, representation, demonstration count, scene) the rollouts of all training seeds are pooled:
`final` counts the last checkpoint's successes; `best` takes, for each seed, the checkpoint with the most
successes *in distribution* and counts that checkpoint's successes in every scene (the paper reports the
maximum over training; choosing the checkpoint on the in-distribution scene keeps the out-of-distribution
numbers from being a maximum over noise as well). The headline uses `best`. Intervals are Wilson 95 %.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from hodor_schemas.files import atomic_path, write_text_atomic

from .representations import REPRESENTATIONS
from .stats import detectable_difference, wilson_interval


def _cell(successes: int, trials: int) -> dict:
    low, high = wilson_interval(successes, trials)
    return {"successes": successes, "trials": trials, "rate": successes / trials if trials else math.nan, "ci95": [low, high]}


def aggregate(profile, evals: list[dict]) -> dict:
    ind = profile.scenes[0]
    cells: dict[tuple, dict] = {}
    for ev in evals:
        run, checkpoints = ev["run"], ev["checkpoints"]
        steps = sorted(checkpoints, key=int)
        best_step = max(steps, key=lambda s: (checkpoints[s][ind]["successes"], int(s)))  # ties: the later one
        for scene in profile.scenes:
            key = (run["task"], run["representation"], run["demos"], scene)
            cell = cells.setdefault(key, {"final": [0, 0], "best": [0, 0], "per_seed": []})
            final, best = checkpoints[steps[-1]][scene], checkpoints[best_step][scene]
            cell["final"][0] += final["successes"]
            cell["final"][1] += final["episodes"]
            cell["best"][0] += best["successes"]
            cell["best"][1] += best["episodes"]
            cell["per_seed"].append({"seed": run["seed"], "best_step": int(best_step),
                                     "final": final["success_rate"], "best": best["success_rate"],
                                     "by_checkpoint": {s: checkpoints[s][scene]["success_rate"] for s in steps}})
    rows = [
        {"task": t, "representation": r, "demos": n, "scene": sc,
         "final": _cell(*c["final"]), "best": _cell(*c["best"]), "per_seed": c["per_seed"]}
        for (t, r, n, sc), c in sorted(cells.items())
    ]
    per_arm = len(profile.seeds) * profile.rollouts
    return {
        "profile": profile.name,
        "headline": "best",
        "rows": rows,
        "rollouts_per_cell": per_arm,
        "detectable_difference": {
            "per_cell": detectable_difference(per_arm),
            "pooled_over_demo_counts": detectable_difference(per_arm * len(profile.demo_counts)),
            "note": "smallest difference between two representations detected with 80% power by a two-sided 5% test",
        },
        "pooled": _pooled(rows, profile),
    }


def _pooled(rows: list[dict], profile) -> list[dict]:
    """Each representation's best- and final-checkpoint rates per task and scene, pooled over demonstration counts."""
    out: dict[tuple, dict[str, list[int]]] = {}
    for row in rows:
        sums = out.setdefault((row["task"], row["representation"], row["scene"]), {"best": [0, 0], "final": [0, 0]})
        for which, counts in sums.items():
            counts[0] += row[which]["successes"]
            counts[1] += row[which]["trials"]
    return [{"task": t, "representation": r, "scene": sc, **_cell(*sums["best"]), "final": _cell(*sums["final"])}
            for (t, r, sc), sums in sorted(out.items())]


def _fmt(cell: dict) -> str:
    low, high = cell["ci95"]
    return f"{cell['rate']:.2f} [{low:.2f}, {high:.2f}]"


def markdown(results: dict, profile, timings: dict, command: str) -> str:
    lines = [
        f"# Franka Kitchen bench, profile `{profile.name}`", "",
        f"Command: `{command}`", "",
        f"Success rate of the best checkpoint (chosen per seed in distribution) with Wilson 95 % intervals, "
        f"{len(profile.seeds)} training seeds x {profile.rollouts} rollouts per cell; final-checkpoint rates in "
        f"results.json. A difference of {results['detectable_difference']['per_cell']:.2f} within a cell, or "
        f"{results['detectable_difference']['pooled_over_demo_counts']:.2f} pooled over demonstration counts, is "
        "detectable with 80 % power.", "",
    ]
    by_key = {(r["task"], r["representation"], r["demos"], r["scene"]): r for r in results["rows"]}
    for task in profile.tasks:
        lines += [f"## {task}", "", "| representation | " + " | ".join(f"{n} demos, {sc}" for sc in profile.scenes for n in profile.demo_counts) + " |",
                  "|---" * (1 + len(profile.scenes) * len(profile.demo_counts)) + "|"]
        for rep in REPRESENTATIONS:
            cells = [_fmt(by_key[(task, rep, n, sc)]["best"]) for sc in profile.scenes for n in profile.demo_counts]
            lines.append(f"| {rep} | " + " | ".join(cells) + " |")
        lines += ["", "Pooled over demonstration counts, best checkpoint (headline) and final checkpoint:", "",
                  "| representation | " + " | ".join(f"{sc}, {which}" for sc in profile.scenes for which in ("best", "final")) + " |",
                  "|---" * (1 + 2 * len(profile.scenes)) + "|"]
        pooled = {(p["representation"], p["scene"]): p for p in results["pooled"] if p["task"] == task}
        for rep in REPRESENTATIONS:
            cells = [_fmt(c) for sc in profile.scenes for c in (pooled[(rep, sc)], pooled[(rep, sc)]["final"])]
            lines.append(f"| {rep} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Time per stage", "",
              "`train` and `eval` add up the seconds of every job (each on one core); `train+eval wall` is the "
              "elapsed time of that stage with the profile's parallel workers.", "", "| stage | seconds |", "|---|---|"]
    lines += [f"| {k} | {v:.0f} |" for k, v in timings.items()]
    return "\n".join(lines) + "\n"


def plot(results: dict, profile, path: Path) -> None:
    """Success against demonstrations per task, one line per representation, one panel per scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks, scenes = profile.tasks, profile.scenes
    fig, axes = plt.subplots(len(tasks), len(scenes), figsize=(4.2 * len(scenes), 3.4 * len(tasks)), squeeze=False, sharey=True)
    by_key = {(r["task"], r["representation"], r["demos"], r["scene"]): r for r in results["rows"]}
    for i, task in enumerate(tasks):
        for j, scene in enumerate(scenes):
            ax = axes[i][j]
            for rep in REPRESENTATIONS:
                cells = [by_key[(task, rep, n, scene)]["best"] for n in profile.demo_counts]
                rates = [c["rate"] for c in cells]
                line, = ax.plot(profile.demo_counts, rates, marker="o", label=rep)
                ax.fill_between(profile.demo_counts, [c["ci95"][0] for c in cells], [c["ci95"][1] for c in cells],
                                color=line.get_color(), alpha=0.15)
            ax.set_title(f"{task}: {'in distribution' if scene == 'ind' else scene}")
            ax.set_xlabel("demonstrations")
            ax.set_xticks(profile.demo_counts)
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
        axes[i][0].set_ylabel("success rate (best checkpoint)")
    # One legend under the panels, where it covers no line or band.
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def write_report(profile, evals: list[dict], out: Path, timings: dict) -> dict:
    command = f"hodor bench kitchen --profile {profile.name} --out {out}"
    results = {**aggregate(profile, evals), "timings_s": timings, "command": command, "profile_settings": _profile_dict(profile)}
    write_text_atomic(out / "results.json", json.dumps(results, indent=1))
    write_text_atomic(out / "results.md", markdown(results, profile, timings, command))
    plot(results, profile, out / "success_vs_demos.png")
    return results


def _profile_dict(profile) -> dict:
    from dataclasses import asdict

    return {**asdict(profile), "checkpoint_steps": profile.checkpoint_steps}
