"""Closed-loop evaluation cost: milliseconds per env step by stage, and rollouts per second, for one checkpoint.

Runs `hodor_bench.evaluate.evaluate` on a trained checkpoint (as `hodor eval` and the bench do) in one process
of one thread, and splits each step into physics, the RGB frame, the simulator masks, the backbone, parts,
slot features and the policy. Model loading and the first (warm-up) episode are not counted. To compare two
versions of the code in one run, call it once per source tree, alternating, on the same machine:

    for i in 1 2 3; do for src in /tmp/before /work/main; do
      PYTHONPATH=$src/src:$src/cli nice .venv/bin/python scripts/timing/rollouts.py --checkpoint RUN --task microwave
    done; done

Prints one JSON line per --num-envs: {"source", "num_envs", "steps", "ms_per_step": {stage: ms}, "steps_per_s",
"rollouts_per_s", ...}; the stages of environments stepped in lockstep add up over the environments.
"""

import argparse
import json
import time
from collections import defaultdict
from pathlib import Path


def timed(table: dict, stage: str, fn):
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            table[stage] += time.perf_counter() - start
    return wrapper


def main() -> None:
    import torch

    torch.set_num_threads(1)
    import hodor_pre
    from hodor_bench import evaluate as evaluation
    from hodor_bench.agents import load_policy

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, help="a run or checkpoint folder trained on a kitchen recording")
    parser.add_argument("--task", default=None, help="default: the trained task")
    parser.add_argument("--scene", default="ind")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--seed", type=int, default=100_000)
    parser.add_argument("--max-steps", type=int, default=None, help="step cap (default: the evaluation's)")
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1], help="environments stepped in lockstep; several: one run each, alternating")
    args = parser.parse_args()

    loaded = load_policy(args.checkpoint)
    task = args.task or loaded.task
    seconds: dict[str, float] = defaultdict(float)
    policy = loaded.policy
    policy.select_action = timed(seconds, "policy", policy.select_action)

    class TimedEnv(evaluation.KitchenEnv):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            self._env.step = timed(seconds, "physics", self._env.step)

        def render(self):
            start = time.perf_counter()
            try:
                return super().render()
            finally:
                seconds["rgb_render"] += time.perf_counter() - start

    evaluation.KitchenEnv = TimedEnv
    config = loaded.env_config(task, args.scene)
    evaluation.evaluate(lambda _env: loaded.agent(task), config, 1, args.seed - 1, max_steps=args.max_steps)  # warm-up
    encoder_timer = loaded.encoder.pipeline.timer.seconds if loaded.encoder else {}
    for num_envs in args.num_envs:
        seconds.clear()
        encoder_timer.clear()
        start = time.perf_counter()
        result = evaluation.evaluate(lambda _env: loaded.agent(task), config, args.episodes, args.seed, max_steps=args.max_steps,
                                     num_envs=num_envs)
        wall = time.perf_counter() - start
        steps = sum(e.steps for e in result.per_episode)
        stages = {**seconds, **encoder_timer}
        stages["other"] = wall - sum(stages.values())
        print(json.dumps({
            "source": str(Path(hodor_pre.__file__).parents[2]),
            "task": task, "episodes": args.episodes, "num_envs": num_envs, "steps": steps, "successes": result.successes,
            "ms_per_step": {k: round(1000 * v / steps, 1) for k, v in stages.items()},
            "ms_per_step_total": round(1000 * wall / steps, 1),
            "steps_per_s": round(steps / wall, 1),
            "rollouts_per_s": round(args.episodes / wall, 4),
        }), flush=True)

if __name__ == "__main__":
    main()
