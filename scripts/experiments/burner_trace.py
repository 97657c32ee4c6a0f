"""Where a bottom-burner oracle of `bc_regime.py` fails: its hand against the knob along each failed rollout.

Trains the cell of the given training seed (the profile's burner setting: `TUNED` without the integral term) on
bc_regime's demonstrations, rolls it out from the bench's evaluation starts, and prints for every failed start
the hand's position relative to the knob (cm, world x y z) and the finger openings every 8 steps. The expert's
`in` target is (0, -3, 0): a hand that closes 3 cm off in x or z has missed the knob's 2.8 cm bar.

    python scripts/experiments/burner_trace.py OUT --seed 2     # OUT: a bc_regime output folder (its demos/)
    python scripts/experiments/burner_trace.py OUT --input target --starts 200019 200029 200031
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from bc_regime import TUNED, ProbeAgent, collect, train_policy
from hodor_bench.bench import EVAL_SEED
from hodor_sim.experts.controller import CartesianController
from hodor_sim.kitchen import KitchenConfig, KitchenEnv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--input", choices=("offset", "target"), default="offset", help="Cell.privileged_input")
    parser.add_argument("--starts", type=int, nargs="+", help="episode seeds to roll out (default: the bench's 20)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cell = replace(TUNED, task="bottom burner", seed=args.seed, integral_gain=0.0, privileged_input=args.input)
    starts = args.starts or [EVAL_SEED + i for i in range(cell.rollouts)]
    policy = train_policy(cell, collect(cell, args.out / "demos", cell.demos))
    env = KitchenEnv(KitchenConfig(task=cell.task, render=False, layout="random", layout_range=cell.layout_range))
    hand = CartesianController(env)  # for its site reading only
    for start in starts:
        obs = env.reset(seed=start)
        agent = ProbeAgent(policy, cell)
        agent.reset(0, obs, env)
        knob = env.data.site("knob2_site").xpos.copy()
        rows = []
        for step in range(env.config.max_steps):
            obs, _, success, _ = env.step(agent.act([0], [obs], [env])[0])
            turned = env.data.joint("knob_Joint_2").qpos[0]
            rows.append((step, np.round((hand.position - knob) * 100, 1), np.round(obs["state"][7:9], 3), turned))
            if success:
                break
        print(f"start {start}: offset {np.round(env.offset * 100, 1)} cm, {'success' if success else 'failure'} in {len(rows)} steps")
        if not success:
            for step, relative, fingers, turned in rows[::8]:
                print(f"    step {step:3d}  hand - knob {relative} cm  fingers {fingers}  knob {turned:+.2f} rad")
    env.close()


if __name__ == "__main__":
    main()
