"""`hodor inspect-cache`: what a slot-tree cache holds, how well its objects were tracked, and what made it.

`CacheView` is the read-only view both inspect commands share: it turns the user's episode, frame and
camera arguments into cache rows (with one-line errors naming what exists) and knows, per episode, which
slots should be filled, so that an invalid slot reads "lost" only where an object should be there:
- task-named entities (the default) are expected in the episodes whose task involves them
  (`episode_active`); elsewhere an invalid slot is "not in task";
- with `--objects all`, slots are filled by SAM's proposals on the first frame, so a slot is expected only
  in the episodes (and cameras) where it was filled then; elsewhere it is "no proposal";
- entities named with `--objects a,b` are expected everywhere.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hodor_schemas import HodorError, episode_rows, locate, open_cache

NOT_A_RESULT = "random weights: not a result"
"""The note every picture and summary of a cache stamped `for_results: false` carries."""


def compact_indices(values) -> str:
    """[0, 1, 2, 5, 7, 8] -> '0-2, 5, 7-8': episode lists stay short in error messages."""
    values = sorted(int(v) for v in values)
    runs: list[list[int]] = []
    for v in values:
        if runs and v == runs[-1][1] + 1:
            runs[-1][1] = v
        else:
            runs.append([v, v])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


def false_runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of every maximal run of False in a 1-d bool array, stop exclusive."""
    padded = np.concatenate([[True], flags.astype(bool), [True]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


class CacheView:
    """A cache opened for reading, with its episodes and entity involvement at hand."""

    def __init__(self, path: str | Path):
        self.path = locate(path)
        # An unfinished cache is still worth inspecting; episodes not yet encoded are refused one by one.
        self.root = open_cache(self.path, require_complete=False)
        attrs = self.root.attrs
        self.attrs = dict(attrs)
        self.episodes = [int(e) for e in self.root["episodes/index"][:]]
        self.lengths = [int(n) for n in self.root["episodes/length"][:]]
        self.done = self.root["episodes/done"][:].astype(bool)
        self.cameras = list(attrs["cameras"])
        self.entities = list(attrs["entities"])
        self.max_parts = int(attrs["max_parts"])
        self.for_results = attrs.get("for_results") is not False
        self.proposals = attrs.get("objects_mode") == "all"
        self.uninvolved = "no proposal" if self.proposals else "not in task"
        """What an invalid slot that no object was expected in reads."""
        active = attrs.get("episode_active") or {}
        # Caches written without `episode_active` (synthetic ones) involve every entity in every episode.
        self._task_active = np.array(
            [active.get(str(ep), [True] * len(self.entities)) for ep in self.episodes], bool
        ).reshape(len(self.episodes), len(self.entities))  # (E, K)

    @property
    def num_frames(self) -> int:
        return int(sum(self.lengths))

    def position(self, episode: int) -> int:
        """Position in episodes/index of a dataset episode index; refuses one that is absent or unfinished."""
        if episode not in self.episodes:
            raise HodorError(
                f"episode {episode} is not in {self.path}: it holds dataset episodes {compact_indices(self.episodes)}"
            )
        pos = self.episodes.index(episode)
        if not self.done[pos]:
            raise HodorError(f"episode {episode} of {self.path} is not encoded yet: re-run the same hodor precompute command to finish the cache")
        return pos

    def rows(self, pos: int) -> slice:
        return episode_rows(self.root, pos)

    def check_frame(self, pos: int, frame: int) -> None:
        n = self.lengths[pos]
        if not 0 <= frame < n:
            raise HodorError(f"frame {frame} is out of range: episode {self.episodes[pos]} has {n} frames (0-{n - 1})")

    def camera(self, name: str) -> str:
        """A camera key, given in full or by its last part (`top` for `observation.images.top`)."""
        matches = [c for c in self.cameras if name in (c, c.rsplit(".", 1)[-1])]
        if len(matches) != 1:
            raise HodorError(f"unknown camera {name!r}: {self.path} has cameras {', '.join(self.cameras)}")
        return matches[0]

    def expected(self, camera: str) -> np.ndarray:
        """(E, K) bool: the slots of each episode that should hold an object (see the module docstring)."""
        if not self.proposals:
            return self._task_active
        first = np.array([self.rows(pos).start for pos in range(len(self.episodes))])
        return self.root[f"cameras/{camera}/objects/valid"][:][first]  # the one read of the whole column

    def task(self, pos: int) -> str:
        tasks = self.attrs.get("episode_tasks") or []
        return tasks[pos] if pos < len(tasks) else ""


def _ratio(num: int, den: int) -> float | None:
    return num / den if den else None


def summarize(path: str | Path) -> dict:
    """Everything `inspect-cache` reports, as JSON types; per-object statistics cover finished episodes only."""
    view = CacheView(path)
    K = len(view.entities)
    ep_of_row = np.repeat(np.arange(len(view.episodes)), view.lengths)  # (T,)
    counted = view.done[ep_of_row]  # (T,) rows of finished episodes
    starts = np.concatenate([[0], np.cumsum(view.lengths)[:-1]]).astype(int)

    objects: dict[str, dict] = {}
    for cam in view.cameras:
        group = view.root[f"cameras/{cam}"]
        valid = group["objects/valid"][:]  # (T, K)
        expected = view.expected(cam)  # (E, K)
        involved = expected[ep_of_row] & counted[:, None]  # (T, K)
        part_valid, parent = group["parts/valid"][:], group["parts/parent"][:]  # (T, P)
        # Parts are counted by their stored parent, not by slot position, so any P layout reads right.
        parts = np.zeros(valid.shape, int)  # (T, K)
        for k in range(K):
            parts[:, k] = (part_valid & (parent == k)).sum(1)
        per_entity = {}
        for k, name in enumerate(view.entities):
            present = involved[:, k] & valid[:, k]
            spans = [
                {"episode": ep, "start": a, "stop": b}
                for pos, ep in enumerate(view.episodes) if view.done[pos] and expected[pos, k]
                for a, b in false_runs(valid[starts[pos]:starts[pos] + view.lengths[pos], k])
            ]
            per_entity[name] = {
                "valid_fraction": _ratio(int(present.sum()), int(involved[:, k].sum())),
                "valid_frames": int(present.sum()),
                "expected_frames": int(involved[:, k].sum()),
                "parts_per_frame": _ratio(int(parts[present, k].sum()), int(present.sum())),
                "parts_max": int(parts[present, k].max()) if present.any() else 0,
                "lost_frames": int(sum(s["stop"] - s["start"] for s in spans)),
                "lost_spans": spans,
            }
        objects[cam] = per_entity

    attrs = view.attrs
    dims = attrs.get("feature_dims", {})
    return {
        "cache": str(view.path),
        "schema_version": attrs["schema_version"],
        "created_at": attrs.get("created_at"),
        "complete": bool(view.done.all()),
        "for_results": view.for_results,
        "note": None if view.for_results else NOT_A_RESULT,
        "dataset": attrs.get("dataset"),
        "episodes": {"count": len(view.episodes), "done": int(view.done.sum()), "index": view.episodes, "length": view.lengths},
        "frames": view.num_frames,
        "cameras": {cam: {"image_size": dims.get(cam, {}).get("image_size")} for cam in view.cameras},
        "entities": view.entities,
        "objects_mode": attrs.get("objects_mode"),
        "unexpected_slot": view.uninvolved,
        "max_parts": view.max_parts,
        "mask_size": attrs.get("mask_size"),
        "episode_tasks": {str(ep): view.task(pos) for pos, ep in enumerate(view.episodes)},
        "objects": objects,
        "preset": attrs.get("preset"),
        "models": attrs.get("models", {}),
        "config": attrs.get("config", {}),
    }


OBJECT_MODES = {"task": "named from each episode's task", "named": "given with --objects", "all": "SAM's proposals, --objects all"}


def _flatten(settings: dict, prefix: str = "") -> list[str]:
    out = []
    for key, value in settings.items():
        if isinstance(value, dict):
            out += _flatten(value, f"{prefix}{key}.")
        else:
            out.append(f"{prefix}{key}={'x'.join(map(str, value)) if isinstance(value, list) else value}")
    return out


def _wrap(items: list[str], indent: str, width: int = 100, sep: str = ", ") -> str:
    lines, line = [], ""
    for item in items:
        if line and len(indent) + len(line) + len(sep) + len(item) > width:
            lines.append(line + sep.rstrip())
            line = item
        else:
            line = f"{line}{sep}{item}" if line else item
    lines.append(line)
    return f"\n{indent}".join(lines)


def format_summary(s: dict, max_spans: int = 4) -> str:
    """The summary as text for a person; `--json` prints `s` itself."""
    pad = " " * 10
    ds = s["dataset"] or {}
    lengths = s["episodes"]["length"]
    lines = [f"cache     {s['cache']} (schema {s['schema_version']}, created {s['created_at'] or 'unknown'})"]
    if s["note"]:
        lines.append(f"NOTE      {s['note']} (preset {s['preset']}: plumbing only)")
    if not s["complete"]:
        lines.append(f"NOTE      incomplete: {s['episodes']['done']} of {s['episodes']['count']} episodes encoded; "
                     "re-run the same hodor precompute command to finish it")
    lines += [
        f"dataset   {ds.get('repo_id')} at {ds.get('root')}, {ds.get('fps')} fps",
        f"episodes  {s['episodes']['count']} (dataset episodes {compact_indices(s['episodes']['index'])}), {s['frames']} frames, "
        f"{min(lengths)}-{max(lengths)} per episode (mean {np.mean(lengths):.1f})",
        "cameras   " + ", ".join(f"{c} {'x'.join(map(str, d['image_size'] or ['?']))}" for c, d in s["cameras"].items()),
        f"entities  {len(s['entities'])} ({OBJECT_MODES.get(s['objects_mode'], 'named')}): "
        + ", ".join(f"{k} {n}" for k, n in enumerate(s["entities"])),
        f"{pad}up to {s['max_parts']} parts per object; masks stored at {'x'.join(map(str, s['mask_size'] or ['?']))}",
    ]
    by_task: dict[str, list[str]] = {}
    for ep, task in s["episode_tasks"].items():
        by_task.setdefault(task or "(no task text)", []).append(ep)
    for i, (task, eps) in enumerate(by_task.items()):
        lines.append(f"{'tasks' if i == 0 else ''}".ljust(10) + f"episode{'s' if len(eps) > 1 else ''} {compact_indices(eps)}: {task}")

    name_width = max([len(f"{k} {n}") for k, n in enumerate(s["entities"])] + [6]) + 2
    for cam, per_entity in s["objects"].items():
        columns = f"  {'object'.ljust(name_width)}{'valid (of frames expected)'.ljust(30)}{'parts/frame'.ljust(14)}"
        lines += ["", cam, columns + "lost spans (episode frames start:stop)"]
        for k, (name, o) in enumerate(per_entity.items()):
            if o["expected_frames"]:
                valid = f"{100 * o['valid_fraction']:.1f}% ({o['valid_frames']}/{o['expected_frames']})"
            else:
                valid = f"- ({s['unexpected_slot']} in every episode)"
            parts = f"{o['parts_per_frame']:.1f} (max {o['parts_max']})" if o["parts_per_frame"] is not None else "-"
            spans = o["lost_spans"]
            lost = "; ".join(f"ep {sp['episode']} {sp['start']}:{sp['stop']}" for sp in spans[:max_spans]) or "none"
            if len(spans) > max_spans:
                lost += f"; ... {len(spans) - max_spans} more ({o['lost_frames']} frames in all)"
            lines.append(f"  {f'{k} {name}'.ljust(name_width)}{valid.ljust(30)}{parts.ljust(14)}{lost}")

    lines.append("")
    for i, (role, model) in enumerate(s["models"].items()):
        details = ", ".join(f"{k} {v}" for k, v in model.items() if k != "id" and v is not None)
        lines.append(f"{'models' if i == 0 else ''}".ljust(10) + f"{role}: {model.get('id')}" + (f" ({details})" if details else ""))
    lines.append("settings  " + _wrap(_flatten(s["config"]), pad))
    return "\n".join(lines)
