"""Sweep tracker settings and backbone input sizes against the simulator's masks (`hodor diagnose tracker`).

The diagnosis (`hodor_bench.tracker_diagnosis`) scores one tracker at one input size; this script loads each
recording's frames and true masks once, encodes them once per input size, and scores every settings variant
on the same features. Record the datasets first (`hodor sim record`); the columns are the report's
(see the module's docstring).

    .venv/bin/python scripts/experiments/measure_tracker.py --dataset /tmp/rec/light_switch --dataset /tmp/rec/bottom_burner \\
        --input-size 224 448 --variant min_area_ratio=0.1 --variant radius=6,topk=10 --json tracker.json
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

import torch

from hodor_pre.backbone import load_backbone
from hodor_pre.precompute_config import resolve_config
from hodor_bench.tracker_diagnosis import (
    ObjectResult, encode, load_episodes, open_recording, parse_settings, resolve_objects, score_episode, track, tracker_for_diagnosis,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", action="append", required=True, help="a hodor sim record recording (repeatable)")
    parser.add_argument("--tracker", default="propagate")
    parser.add_argument("--objects", help="comma-separated kitchen objects, or all (default: each recording's task object)")
    parser.add_argument("--frames", default="dataset", choices=("dataset", "render"))
    parser.add_argument("--input-size", type=int, nargs="+", default=[448], help="backbone input sizes (square)")
    parser.add_argument("--variant", action="append", default=[], metavar="FIELD=VALUE[,...]",
                        help="tracker settings measured besides the defaults (repeatable)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (1 is fastest on a shared machine)")
    parser.add_argument("--json", type=Path, help="also write the rows here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    variants = {"default": {}, **{v: parse_settings(v.split(",")) for v in args.variant}}
    for settings in variants.values():
        tracker_for_diagnosis(args.tracker, settings, "cpu")  # bad settings fail before anything is loaded
    rows = []
    for dataset in args.dataset:
        record = open_recording(dataset)
        names = resolve_objects(record, args.objects.split(",") if args.objects else None)
        episodes = load_episodes(dataset, record, names, args.frames)
        for size in args.input_size:
            preset = resolve_config("offline", {"input_size": (size, size)})
            backbone = load_backbone(preset.backbone, "cpu", preset.input_size)
            frames = [encode(backbone, episode.images) for episode in episodes]
            for variant, settings in variants.items():
                results: dict[str, ObjectResult] = {}
                for episode, inputs in zip(episodes, frames):
                    masks, valid = track(tracker_for_diagnosis(args.tracker, settings, "cpu"), inputs, episode.truth[0])
                    score_episode(results, names, episode.truth, masks, valid)
                for name, result in results.items():
                    result.summarise()
                    rows.append({"dataset": dataset, "task": record["task"], "input_size": size, "variant": variant,
                                 "object": name, **{k: v for k, v in asdict(result).items() if k not in ("iou", "copy_iou", "valid")}})
                    print(_row(rows[-1]), flush=True)
    if args.json:
        args.json.write_text(json.dumps({"tracker": args.tracker, "variants": variants, "rows": rows}, indent=2))


def _row(r: dict) -> str:
    fmt = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
    return (f"| {r['task']} | {r['input_size']} | {r['variant']} | {r['object']} | {r['episodes']} | {fmt(r['mean_iou'])} | "
            f"{fmt(r['copy_mean_iou'])} | {fmt(r['lost_fraction'])} | {fmt(r['last_iou'])} | {fmt(r['hidden_invalid'])} ({r['hidden_frames']}) |")


if __name__ == "__main__":
    main()
