"""Measure the label-propagation tracker against the simulator's exact masks on kitchen demonstrations.

Each episode's frames go through the offline backbone (MobileNetV2, ImageNet weights); a tracker starts
from the simulator's masks of the first frame and is stepped through the others, and every tracked mask is
compared with the mask the simulator renders from that frame's physics state. Objects: the task's object,
or (`--objects all`) every kitchen object visible on the first frame, tracked together.

Per task and object (frames after the first, pooled over episodes):
- IoU: mean IoU over the frames where the object is visible (a lost object scores 0 there);
- last: IoU at the episode's last frame, averaged over episodes;
- valid: fraction of the visible frames on which the tracker still reports the object;
- copy, copy last: the same two IoUs for the first frame's true mask copied to every frame (the camera is
  fixed, so only what moves, a door or the arm in front, separates the tracker from this baseline);
- grid, grid last: the same two IoUs for each frame's *true* mask after the round trip through the patch
  grid (pooled to it, then read out like the tracker's output): what a perfect track keeps at that grid;
- hidden->invalid: on frames where the true mask is empty, the fraction on which the tracker reports the
  object invalid (number of such frames in brackets).

Without --dataset, records `--episodes` demonstrations of each of `--tasks` first.

    .venv/bin/python scripts/measure_tracker.py --episodes 3 --seed 11 --record-dir /tmp/tracker-data
    .venv/bin/python scripts/measure_tracker.py --dataset /tmp/tracker-data/microwave --objects all \\
        --input-size 224 448 --variant min_area_ratio=0.1 --variant radius=6,topk=10 --json tracker.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from hodor_pre.backbone import load_backbone
from hodor_pre.encoder import FrameInput
from hodor_pre.lerobot_io import decode_frames, open_lerobot, read_column, read_frame_table
from hodor_pre.models import MOBILENET_V2
from hodor_pre.tracking import LabelPropagationTracker, TrackerConfig, mask_iou
from hodor_sim.kitchen import TASKS, CameraConfig, KitchenEnv
from hodor_sim.objects import KITCHEN_OBJECTS, KitchenMasks
from hodor_sim.record import RecordConfig, record
from hodor_sim.replay import KitchenReplay

DEFAULT = "default"


def parse_variant(spec: str) -> tuple[str, TrackerConfig]:
    """'min_area_ratio=0.1,radius=6' -> (spec, TrackerConfig with those fields changed)."""
    defaults = dataclasses.asdict(TrackerConfig())
    changes = {}
    for item in spec.split(","):
        name, _, value = item.partition("=")
        if name not in defaults:
            raise SystemExit(f"--variant {spec!r}: {name!r} is not a TrackerConfig field ({', '.join(defaults)})")
        changes[name] = type(defaults[name])(value)
    return spec, TrackerConfig(**changes)


def record_datasets(args, out: Path) -> list[Path]:
    """Record `args.episodes` demonstrations of each of `args.tasks` under `out`, one dataset per task."""
    paths = []
    for task in args.tasks:
        path = out / task.replace(" ", "_")
        cfg = RecordConfig(task=task, episodes=args.episodes, seed=args.seed, image_size=args.image_size)
        summary = record(cfg, path, overwrite=True)
        print(f"recorded {path}: {summary.kept} episodes, {sum(summary.steps)} frames")
        paths.append(path)
    return paths


def grid_round_trip(tracker: LabelPropagationTracker, truth: torch.Tensor) -> torch.Tensor:
    """True masks (T, K, H, W) through the tracker's own grid labels and mask readout (its private helpers,
    so the ceiling quantises exactly as the tracker does)."""
    return torch.stack([tracker._masks(tracker._grid_labels(m, m.flatten(1).any(1)))[0] for m in truth])


def frame_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU of corresponding masks, (T, K, H, W) x (T, K, H, W) -> (T, K)."""
    return torch.stack([mask_iou(x, y).diagonal() for x, y in zip(a, b)])


class Tally:
    """Results of one (input size, tracker, task, object), pooled over its episodes."""

    def __init__(self):
        self.iou, self.valid, self.copy, self.grid, self.hidden_invalid = [], [], [], [], []
        self.last, self.copy_last, self.grid_last = [], [], []
        self.episodes = 0

    def add(self, iou, valid, copy, grid, visible) -> None:
        """One episode's frames after the first, each (T - 1,): IoUs, validity and true visibility."""
        self.episodes += 1
        self.iou += iou[visible].tolist()
        self.valid += valid[visible].float().tolist()
        self.copy += copy[visible].tolist()
        self.grid += grid[visible].tolist()
        self.hidden_invalid += (~valid[~visible]).float().tolist()
        if visible[-1]:
            self.last.append(float(iou[-1]))
            self.copy_last.append(float(copy[-1]))
            self.grid_last.append(float(grid[-1]))

    def row(self) -> dict:
        mean = lambda xs: float(np.mean(xs)) if xs else None  # noqa: E731
        return {
            "episodes": self.episodes, "visible_frames": len(self.iou), "iou": mean(self.iou), "iou_last": mean(self.last),
            "valid": mean(self.valid), "copy_iou": mean(self.copy), "copy_last": mean(self.copy_last),
            "grid_iou": mean(self.grid), "grid_last": mean(self.grid_last),
            "hidden_frames": len(self.hidden_invalid), "hidden_invalid": mean(self.hidden_invalid),
        }


def measure_episode(truth, frames, configs, objects, tallies, key) -> None:
    """Track one episode, truth (T, K, H, W) bool with its T frames (FrameInput), with every tracker config,
    and add its results to `tallies[(*key, config name, object)]`."""
    start = truth[0].flatten(1).any(1)  # (K,)
    probe = LabelPropagationTracker()
    probe.reset(frames[0], truth[0], start)
    later = truth[1:]
    visible = later.flatten(2).any(2)  # (T - 1, K)
    copy = frame_iou(truth[:1].expand_as(later), later)
    grid = frame_iou(grid_round_trip(probe, later), later)
    for name, config in configs:
        tracker = LabelPropagationTracker(config)
        tracker.reset(frames[0], truth[0], start)
        masks, valid = (torch.stack(x) for x in zip(*(tracker.step(f) for f in frames[1:])))
        iou = frame_iou(masks, later)
        for k in start.nonzero().flatten().tolist():
            tallies[(*key, name, objects[k])].add(iou[:, k], valid[:, k], copy[:, k], grid[:, k], visible[:, k])


def markdown(rows: list[dict]) -> str:
    fmt = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
    lines = [
        "| input | tracker | task | object | eps | IoU | last | valid | copy | copy last | grid | grid last | hidden->invalid |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        hidden = f"{fmt(r['hidden_invalid'])} ({r['hidden_frames']})"
        lines.append(
            f"| {r['input_size']} | {r['tracker']} | {r['task']} | {r['object']} | {r['episodes']} | {fmt(r['iou'])} | "
            f"{fmt(r['iou_last'])} | {fmt(r['valid'])} | {fmt(r['copy_iou'])} | {fmt(r['copy_last'])} | "
            f"{fmt(r['grid_iou'])} | {fmt(r['grid_last'])} | {hidden} |"
        )
    return "\n".join(lines)


def measure(args, datasets: list[Path], configs: list[tuple[str, TrackerConfig]]) -> list[dict]:
    backbones = {size: load_backbone(MOBILENET_V2, "cpu", (size, size)) for size in args.input_size}
    metas = [KitchenReplay.read_recording(path) for path in datasets]  # recorded above
    tallies: dict[tuple, Tally] = defaultdict(Tally)
    bar = tqdm(total=sum(len(m["episode_steps"]) for m in metas), unit="episode", desc="track", dynamic_ncols=True)
    for path, meta in zip(datasets, metas):
        task, camera_key = meta["task"], meta["camera_key"]
        objects = [task] if args.objects == "task" else list(KITCHEN_OBJECTS)
        camera = CameraConfig.from_dict(meta["camera"])
        env = KitchenEnv(task=task, render=False)  # only its model is needed, to render states
        renderer = KitchenMasks(env.model, objects, camera, meta["image_size"])
        src = open_lerobot(str(path), None, None, [camera_key])
        table = read_frame_table(src)
        for episode in src.episodes:
            frames = decode_frames(src, episode, camera_key, table.timestamp[table.episode_index == episode])
            states = read_column(src, episode, "sim.state")
            truth = torch.from_numpy(np.stack([renderer.render(s)[0] for s in states]))  # (T, K, H, W)
            for size, backbone in backbones.items():
                batches = range(0, len(frames), args.batch_size)
                features = torch.cat([backbone(frames[i : i + args.batch_size]).patches for i in batches])
                inputs = [FrameInput(image=image, patches=patches) for image, patches in zip(frames, features)]
                measure_episode(truth, inputs, configs, objects, tallies, (size, task))
            bar.set_postfix(task=task, frames=len(frames))
            bar.update()
        renderer.close()
        env.close()
    bar.close()
    # Rows grouped by input size, then tracker, in the order asked for; tasks and objects in kitchen order.
    order = lambda key: (args.input_size.index(key[0]), [n for n, _ in configs].index(key[2]),  # noqa: E731
                         list(KITCHEN_OBJECTS).index(key[1]), list(KITCHEN_OBJECTS).index(key[3]))
    return [
        {"input_size": size, "tracker": name, "task": task, "object": obj, **tallies[size, task, name, obj].row()}
        for size, task, name, obj in sorted(tallies, key=order)
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", type=Path, action="append", default=[],
                        help="a `hodor sim record` dataset (repeatable); without one, record")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS, metavar="TASK", help="tasks to record")
    parser.add_argument("--episodes", type=int, default=3, help="episodes to record per task")
    parser.add_argument("--seed", type=int, default=11, help="first recording seed")
    parser.add_argument("--image-size", type=int, default=224, help="recorded frame size")
    parser.add_argument("--record-dir", type=Path, help="keep the recordings here (default: a temporary folder)")
    parser.add_argument("--objects", choices=("task", "all"), default="task")
    parser.add_argument("--input-size", type=int, nargs="+", default=[448], help="backbone input sizes (the offline preset: 448)")
    parser.add_argument("--variant", action="append", default=[], metavar="FIELD=VALUE[,...]",
                        help="a TrackerConfig variant measured besides the default (repeatable)")
    parser.add_argument("--batch-size", type=int, default=16, help="frames per backbone call")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (1 is fastest on a shared machine)")
    parser.add_argument("--json", type=Path, help="also write the rows here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.use_deterministic_algorithms(True)

    configs = [(DEFAULT, TrackerConfig())] + [parse_variant(v) for v in args.variant]
    with tempfile.TemporaryDirectory() as scratch:
        datasets = args.dataset or record_datasets(args, args.record_dir or Path(scratch))
        rows = measure(args, datasets, configs)
    print(markdown(rows))
    if args.json:
        report = {
            "datasets": [str(p) for p in datasets], "objects": args.objects, "backbone": MOBILENET_V2,
            "trackers": {name: dataclasses.asdict(c) for name, c in configs}, "rows": rows,
        }
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
