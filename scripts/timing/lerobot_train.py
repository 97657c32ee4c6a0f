"""Benchmark of the LeRobot plugin: training steps per second of `lerobot-train --policy.type=hodor` against
`hodor train`, on the same dataset, cache, model and batch size.

Both run as a user runs them (subprocesses of the installed commands, on the CPU) and are interleaved round by
round, so that other load on the machine falls on both alike. Each rate is the steady state over the run's
later logging windows, the first window (model building, first batches) left out:
- `hodor train`: the `steps_per_s` of metrics.jsonl's rows after the first;
- `lerobot-train`: steps between its first and last log lines over the time between them, each line stamped
  when it arrives (lerobot's own `updt_s` leaves out the step's data loading).

    .venv/bin/python scripts/timing/lerobot_train.py --dataset ROOT --repo-id ID --cache C [--steps 300] \
        [--batch-size 64] [--rounds 2] [--num-workers 0] [--out results.json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BIN = Path(sys.executable).parent
LOG_EVERY = 25
STEP_LINE = re.compile(r"\bstep:(\d+)\b")


def hodor_train_rate(args, out: Path) -> float:
    command = [
        str(BIN / "hodor"), "train", "--cache", str(args.cache), "--out", str(out), "--steps", str(args.steps),
        "--batch-size", str(args.batch_size), "--log-every", str(LOG_EVERY), "--val-every", str(args.steps),
        "--save-every", str(args.steps), "--device", "cpu", "--no-progress",
    ]
    subprocess.run(command, check=True, capture_output=True, text=True)
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    rates = [row["steps_per_s"] for row in rows if "steps_per_s" in row][1:]
    return statistics.mean(rates)


def lerobot_train_rate(args, out: Path) -> float:
    command = [
        str(BIN / "lerobot-train"), "--policy.type=hodor", f"--policy.cache={args.cache}", f"--dataset.repo_id={args.repo_id}",
        f"--dataset.root={args.dataset}", "--steps", str(args.steps), "--batch_size", str(args.batch_size),
        "--log_freq", str(LOG_EVERY), "--save_freq", str(args.steps), "--output_dir", str(out), "--policy.device=cpu",
        f"--num_workers={args.num_workers}", "--policy.push_to_hub=false", "--wandb.enable=false",
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    stamps: list[tuple[int, float]] = []
    with subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env) as process:
        tail = []
        for line in process.stdout:
            tail = (tail + [line])[-20:]
            match = STEP_LINE.search(line)
            if match:
                stamps.append((int(match.group(1)), time.perf_counter()))
    if process.returncode != 0:
        raise SystemExit(f"lerobot-train failed:\n{''.join(tail)}")
    (first, t0), (last, t1) = stamps[0], stamps[-1]
    return (last - first) / (t1 - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, required=True, help="LeRobot dataset root")
    parser.add_argument("--repo-id", required=True, help="its repo id (meta/info.json does not hold it)")
    parser.add_argument("--cache", type=Path, required=True, help="its slot-tree cache")
    parser.add_argument("--steps", type=int, default=300, help="steps per run (rates leave out the first window of 25)")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds of one run each")
    parser.add_argument("--num-workers", type=int, default=0,
                        help="lerobot-train's --num_workers (0: its frames are decoded in the training process); hodor train "
                        "runs with its defaults")
    parser.add_argument("--out", type=Path, help="write the figures here as JSON")
    args = parser.parse_args()

    rates: dict[str, list[float]] = {"hodor train": [], "lerobot-train": []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            rates["hodor train"].append(hodor_train_rate(args, Path(tmp) / f"hodor-{r}"))
            rates["lerobot-train"].append(lerobot_train_rate(args, Path(tmp) / f"lerobot-{r}"))
            print(f"round {r + 1}: hodor train {rates['hodor train'][-1]:.2f} steps/s, lerobot-train {rates['lerobot-train'][-1]:.2f} steps/s")
    mean = {name: statistics.mean(values) for name, values in rates.items()}
    ratio = mean["hodor train"] / mean["lerobot-train"]
    print(f"mean: hodor train {mean['hodor train']:.2f} steps/s, lerobot-train {mean['lerobot-train']:.2f} steps/s; "
          f"hodor train / lerobot-train = {ratio:.2f}")
    if args.out:
        args.out.write_text(json.dumps({"settings": {k: str(v) for k, v in vars(args).items()}, "rates": rates, "mean": mean,
                                        "ratio": ratio}, indent=1))


if __name__ == "__main__":
    main()
