"""The bench's evaluations as outcome matrices: per (task, representation, demonstrations, scene), the
final checkpoint's successes of each training run (rows) from each evaluation start (columns).

The report's statistics resample runs and starts (hodor_bench.stats), so they need the episodes, not the
counts, and the columns of every cell of a task and scene must be the same starts in the same order: that
is what lets a paired difference resample a start for both policies at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from hodor_schemas import HodorError

from .stats import Term


@dataclass
class Cell:
    starts: tuple[int, ...]
    """Episode seeds of the columns, ascending."""
    seeds: list[int] = field(default_factory=list)
    """Training seed of each row."""
    rows: list[np.ndarray] = field(default_factory=list)
    by_checkpoint: list[dict[str, float]] = field(default_factory=list)
    """Each run's success rate per checkpoint step, in step order."""

    @property
    def outcomes(self) -> np.ndarray:
        return np.stack(self.rows)


def _episodes(result: dict) -> tuple[tuple[int, ...], np.ndarray]:
    episodes = sorted(result["per_episode"], key=lambda e: e["seed"])
    return tuple(e["seed"] for e in episodes), np.array([float(e["success"]) for e in episodes])


def checkpoint_steps(checkpoints: dict) -> list[str]:
    """The evaluation JSON's checkpoint keys by training step (as numbers: "1000" comes after "800")."""
    return sorted(checkpoints, key=int)


def collect(evals: list[dict], scenes: tuple[str, ...]) -> dict[tuple, Cell]:
    """Cells keyed (task, representation, demos, scene), their rows in the order of `evals`."""
    cells: dict[tuple, Cell] = {}
    starts_of: dict[tuple[str, str], tuple[int, ...]] = {}
    for ev in evals:
        run, checkpoints = ev["run"], ev["checkpoints"]
        steps = checkpoint_steps(checkpoints)
        for scene in scenes:
            starts, outcomes = _episodes(checkpoints[steps[-1]][scene])
            if starts_of.setdefault((run["task"], scene), starts) != starts:
                raise HodorError(f"the evaluations of {run['task']!r} in {scene!r} were not all made from the same "
                                 f"starts ({run['representation']}, {run['demos']} demos, seed {run['seed']} differs): "
                                 "delete the stale ones under evals/ and rerun the bench")
            cell = cells.setdefault((run["task"], run["representation"], run["demos"], scene), Cell(starts))
            cell.seeds.append(run["seed"])
            cell.rows.append(outcomes)
            cell.by_checkpoint.append({s: checkpoints[s][scene]["success_rate"] for s in steps})
    return dict(sorted(cells.items()))


def terms(cells: dict[tuple, Cell], keys: list[tuple], weight: float) -> list[Term]:
    """The cells' terms, each with `weight`, sharing starts per (task, scene) as the evaluations did."""
    return [Term(cells[k].outcomes, weight, starts=(k[0], k[3])) for k in keys]


def swing(rates: dict[str, float]) -> float | None:
    """Mean absolute change of a run's success rate between consecutive checkpoints (None with one): how
    much the reported number depends on which checkpoint is reported."""
    values = list(rates.values())
    if len(values) < 2:
        return None
    return float(np.mean(np.abs(np.diff(values))))
