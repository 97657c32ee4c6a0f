"""Measure the scripted experts: success rate, episode length and time per episode.

Runs N episodes per task, scene and action-noise level without rendering, for example
    python scripts/experiments/expert_check.py --episodes 10 --first-seed 5 --action-noise 0 0.1
    python scripts/experiments/expert_check.py --scene kettle-moved doors-open --action-noise 0
    python scripts/experiments/expert_check.py --layout random --range 0.04 0.08 0.15 --action-noise 0
An episode ends at the first successful step or at the task's step cap. "disturbed" is
the largest change of any other object's joints in an episode (m or rad; the kettle's
position counts as one), i.e. how much an expert knocks the rest of the kitchen about. `--phases` also counts how
the experts' phases ended over the episodes (`ScriptedExpert.phase_ends`: on their criterion, their timer or a retry).
    python scripts/experiments/expert_check.py --tasks microwave --layout random --first-seed 0 --episodes 40 --action-noise 0.05 --phases
`--swing-tolerances` and `--burner-turn` run the experts with bc_regime's Cell settings of those names instead of their own:
    python scripts/experiments/expert_check.py --tasks "hinge cabinet" --layout random --range 0.1 --first-seed 0 --episodes 40 --action-noise 0.05 --phases --swing-tolerances 0.025 0.025
`--action-space ee` runs them as a recording in that space does (hodor_sim.end_effector): their labels executed by
their controller, the move to ready in the reset (not counted in the steps):
    python scripts/experiments/expert_check.py --tasks "bottom burner" --layout random --range 0.1 --first-seed 0 --episodes 40 --action-noise 0.05 --action-space ee
"""

from __future__ import annotations

import argparse
import collections
import itertools
import time
from dataclasses import replace

import numpy as np

from hodor_sim.end_effector import EndEffectorKitchen, expert_actions, make_kitchen
from hodor_sim.experts import EXPERTS, make_expert
from hodor_sim.kitchen import ACTION_SPACES, ARM_DOF, OBS_ELEMENT_INDICES, TASKS, KitchenConfig, KitchenEnv
from hodor_sim.furniture import LAYOUTS
from hodor_sim.scenes import SCENES

def disturbance(env: KitchenEnv, start: np.ndarray) -> float:
    # qpos holds the robot, then the hinged and sliding objects, then the kettle's free joint.
    kettle = env.model.joint("kettle").qposadr[0]
    change = np.abs(env.data.qpos - start)
    change[OBS_ELEMENT_INDICES[env.task]] = 0.0
    moved = np.linalg.norm(env.data.qpos[kettle : kettle + 3] - start[kettle : kettle + 3])
    return float(max(change[ARM_DOF + 2 : kettle].max(), moved))


def run_episode(env: KitchenEnv, expert, seed: int) -> tuple[bool, int, float]:
    """(success, steps, disturbance) of one episode; its phase ends stay in `expert.phase_ends`."""
    env.reset(seed)
    act = expert_actions(env, expert)
    start = env.data.qpos.copy()
    success = False
    for _ in range(env.config.max_steps):
        _, _, success, _ = env.step(act())
        if success:
            break
    return success, env.steps, disturbance(env, start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS, metavar="TASK")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=5)
    parser.add_argument("--init-noise", type=float, default=KitchenConfig.init_noise)
    parser.add_argument("--action-noise", type=float, nargs="+", default=[0.0, 0.1])
    parser.add_argument("--scene", nargs="+", default=["ind"], choices=SCENES, metavar="SCENE",
                        help=f"scenes of hodor_sim.scenes: {', '.join(SCENES)}")
    parser.add_argument("--layout", default="fixed", choices=LAYOUTS, help="fixed, or random furniture offsets")
    parser.add_argument("--range", type=float, nargs="+", default=[KitchenConfig.layout_range], metavar="M",
                        help="half-widths (m) of the random layout's offset, one row each")
    parser.add_argument("--integral-gain", type=float, default=None,
                        help="the experts' controller's integral gain (default: each expert's own controller_config)")
    parser.add_argument("--verbose", action="store_true", help="print every episode")
    parser.add_argument("--phases", action="store_true", help="count how the phases ended, on each row's next line")
    parser.add_argument("--swing-tolerances", type=float, nargs=2, metavar=("ENTRY", "HOOK"),
                        help="the swing-door experts' entry and hook tolerances (m; default: their own)")
    parser.add_argument("--burner-turn", type=float, nargs="+", metavar="RAD",
                        help="the burner expert's turn, then its turn lead (rad; no lead: the ramped turn; default: its own)")
    parser.add_argument("--action-space", default="joint", choices=ACTION_SPACES,
                        help="ee: the labels of a recording in the end-effector space, executed by the expert's controller")
    args = parser.parse_args()
    if args.action_space == "ee" and (args.integral_gain is not None or args.swing_tolerances or args.burner_turn):
        parser.error("--action-space ee runs each kitchen's own script: drop --integral-gain, --swing-tolerances and --burner-turn")

    seeds = range(args.first_seed, args.first_seed + args.episodes)
    ranges = args.range if args.layout == "random" else [0.0]
    print(f"{'task':<15}{'scene':<22}{'range':>7}{'act.noise':>10}{'success':>9}{'steps mean':>12}{'steps max':>11}"
          f"{'s/episode':>11}{'disturbed':>11}  failed seeds")
    for task in args.tasks:
        for scene, layout_range, action_noise in itertools.product(args.scene, ranges, args.action_noise):
            config = KitchenConfig(task=task, render=False, init_noise=args.init_noise,
                                   action_noise=action_noise, scene=scene, layout=args.layout,
                                   layout_range=layout_range, action_space=args.action_space)
            with make_kitchen(config) as env:
                own = EXPERTS[task].controller_config
                if isinstance(env, EndEffectorKitchen):
                    expert = env.script
                else:
                    expert = make_expert(task, env, own if args.integral_gain is None else replace(own, integral_gain=args.integral_gain))
                if args.swing_tolerances or args.burner_turn:
                    from bc_regime import with_settings  # loads torch, which the other rows do not need

                    turn = args.burner_turn and (args.burner_turn + [None])[:2]
                    expert = with_settings(expert, args.swing_tolerances, turn)
                results, times, ends = [], [], collections.Counter()
                for seed in seeds:
                    start = time.perf_counter()
                    results.append(run_episode(env, expert, seed))
                    times.append(time.perf_counter() - start)
                    ends.update(expert.phase_ends)
                    if args.verbose:
                        print(f"  {task} {scene} noise={action_noise} seed={seed}: {results[-1]}")
            ok, steps, disturbed = (np.array(column) for column in zip(*results))
            failed = [s for s, good in zip(seeds, ok) if not good]
            print(f"{task:<15}{scene:<22}{layout_range:>7.2f}{action_noise:>10.2f}{ok.mean():>9.2f}{steps.mean():>12.1f}"
                  f"{steps.max():>11d}{np.mean(times):>11.2f}{disturbed.max():>11.3f}"
                  f"  {failed or ''}")
            if args.phases:
                print("  phase ends: " + ", ".join(f"{name} {how} {n}" for (name, how), n in sorted(ends.items())))


if __name__ == "__main__":
    main()
