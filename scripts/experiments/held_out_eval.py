"""Bench runs evaluated from the held-out starts of bc_regime's `Cell.held_out` (seed 200000 on), on which no setting
was chosen: their checkpoints under other ways of executing the chunks, or runs trained again through the bench's
own `train_job` at other steps. One JSON line per evaluation.

    python scripts/experiments/held_out_eval.py execution BENCH/runs/microwave/oracle/n100-s0 ...
    python scripts/experiments/held_out_eval.py retrain CACHE OUT --task microwave --representation oracle --steps 5000 --seeds 0 1
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import torch

from bc_regime import HELD_OUT_SEED
from hodor_bench.agents import load_policy
from hodor_bench.bench import EVAL_SEED, PROFILES, Run, train_job
from hodor_bench.evaluate import evaluate

EXECUTIONS = {
    "ensemble 0.01 (default)": {"temporal_ensemble": True, "temporal_ensemble_coeff": 0.01},
    "ensemble 0.1": {"temporal_ensemble": True, "temporal_ensemble_coeff": 0.1},
    "ensemble 0.5": {"temporal_ensemble": True, "temporal_ensemble_coeff": 0.5},
    "ensemble -0.1": {"temporal_ensemble": True, "temporal_ensemble_coeff": -0.1},
    "ensemble -0.5": {"temporal_ensemble": True, "temporal_ensemble_coeff": -0.5},
    "open loop, 1 action": {"temporal_ensemble": False, "n_action_steps": 1},
    "open loop, 4 actions": {"temporal_ensemble": False, "n_action_steps": 4},
}
"""How a policy's chunks are executed (`PolicyConfig` fields): ACT's ensemble weighs chunk i, oldest first, by
exp(-coefficient x i), so a negative coefficient favours the newest; open loop executes a chunk's first actions."""


def rate(loaded, starts: int, count: int) -> float:
    return evaluate(lambda _env: loaded.agent(), loaded.env_config(), count, starts, num_envs=4).success_rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="mode", required=True)
    execution = sub.add_parser("execution", help="checkpoints under every way of executing in EXECUTIONS")
    execution.add_argument("runs", nargs="+", type=Path)
    retrain = sub.add_parser("retrain", help="runs trained again through the bench's train_job at other steps")
    retrain.add_argument("cache")
    retrain.add_argument("out", type=Path)
    retrain.add_argument("--task", required=True)
    retrain.add_argument("--representation", required=True)
    retrain.add_argument("--steps", type=int, required=True)
    retrain.add_argument("--demos", type=int, default=100)
    retrain.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--episodes", type=int, default=40, help="held-out starts per evaluation")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.mode == "execution":
        for run in args.runs:
            loaded = load_policy(run)
            trained = loaded.policy.config
            for name, fields in EXECUTIONS.items():
                loaded.policy.config = replace(trained, **fields)
                print(json.dumps({"run": str(run), "execution": name, "held_out": rate(loaded, HELD_OUT_SEED, args.episodes)}), flush=True)
        return
    profile = replace(PROFILES["standard"], task_steps=((args.task, args.steps),))
    for seed in args.seeds:
        run = Run(args.task, args.representation, args.demos, seed)
        train_job(run, args.cache, str(args.out), profile)
        loaded = load_policy(run.path(args.out) / "checkpoints" / f"step-{args.steps}")
        print(json.dumps({"run": str(run.path(args.out)), "steps": args.steps, "bench_starts": rate(loaded, EVAL_SEED, 25),
                          "held_out": rate(loaded, HELD_OUT_SEED, args.episodes)}), flush=True)


if __name__ == "__main__":
    main()
