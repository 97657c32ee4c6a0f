"""The README's main job: the whole HODOR loop in the Franka Kitchen, offline, on a CPU.

1. record scripted demonstrations of one task as a LeRobot dataset (`hodor sim record`);
2. precompute slot trees with the `offline` preset (simulator masks, MobileNetV2 ImageNet features);
3. train a HODOR policy briefly (`hodor train`);
4. evaluate it closed loop with the online encoder (`hodor eval`), and the expert from the same starts;
5. draw one frame's slot tree (`hodor inspect-tree`) and write a summary.

A short run on 2 cores: a handful of demonstrations and a few minutes of training, so the success rate it
prints says that the loop works, not how well HODOR does (see `hodor bench kitchen` for that).
"""

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

HODOR = str(Path(sys.executable).with_name("hodor"))
MARKER = ".hodor-demo"


def run(*args: str) -> None:
    print(f"\n$ hodor {' '.join(args)}", flush=True)
    code = subprocess.run([HODOR, *args]).returncode
    if code:  # the command printed its own one-line error
        sys.exit(f"error: the demo stopped: `hodor {args[0]}` exited {code} (its message is above)")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("demo-output"))
    parser.add_argument("--task", default="slide cabinet")
    parser.add_argument("--demos", type=int, default=8)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--rollouts", type=int, default=4)
    args = parser.parse_args(argv)
    out = args.out
    if out.exists():
        # A rerun replaces its own earlier output, and nothing else.
        if not (out / MARKER).is_file():
            sys.exit(f"error: {out} exists and was not written by this demo: pass another --out or remove it")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    (out / MARKER).write_text("written by scripts/demo.py; a rerun replaces this folder\n")
    start = time.time()
    stages = {}

    def stage(name, *cmd):
        t = time.time()
        run(*cmd)
        stages[name] = round(time.time() - t, 1)

    data, cache, run_dir = out / "dataset", out / "cache.zarr", out / "run"
    stage("record", "sim", "record", "--env", "kitchen", "--task", args.task, "--episodes", str(args.demos), "--seed", "0", "--out", str(data))
    stage("precompute", "precompute", "--dataset", str(data), "--out", str(cache), "--preset", "offline")
    stage("train", "train", "--cache", str(cache), "--out", str(run_dir), "--steps", str(args.steps), "--seed", "0")
    stage("eval policy", "eval", "--checkpoint", str(run_dir), "--env", "kitchen", "--task", args.task,
          "--episodes", str(args.rollouts), "--seed", "1000", "--out", str(out / "eval.json"), "--video", str(out / "videos"))
    stage("eval expert", "eval", "--expert", "--env", "kitchen", "--task", args.task, "--episodes", str(args.rollouts),
          "--seed", "1000", "--out", str(out / "eval-expert.json"))
    stage("inspect", "inspect-tree", "--cache", str(cache), "--episode", "0", "--frame", "20", "--out", str(out / "tree.png"))

    policy = json.loads((out / "eval.json").read_text())
    expert = json.loads((out / "eval-expert.json").read_text())
    summary = {
        "task": args.task, "demonstrations": args.demos, "train_steps": args.steps,
        "policy_success_rate": policy["success_rate"], "expert_success_rate": expert["success_rate"],
        "rollouts": args.rollouts, "seconds_per_stage": stages, "total_seconds": round(time.time() - start, 1),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"\npolicy {policy['successes']}/{policy['episodes']} successes, expert {expert['successes']}/{expert['episodes']} "
          f"from the same starts ({args.demos} demonstrations, {args.steps} training steps)")
    print(f"outputs in {out}/: dataset/, cache.zarr, run/, eval.json, eval-expert.json, videos/, tree.png, summary.json")
    print(f"done in {summary['total_seconds']:.0f} s: " + ", ".join(f"{k} {v:.0f} s" for k, v in stages.items()))


if __name__ == "__main__":
    main()
