"""`hodor sim record`: scripted kitchen demonstrations written as a LeRobot dataset.

Attempt k starts from seed `seed + k` (initial-state noise and action noise both follow from it); only
successful attempts are kept, until `episodes` are kept or `max_attempts` is reached. The expert's own
action is the label (`action`); the environment executes it with action noise added, which is how the
demonstrations vary (the executed action is kept as `sim.applied_action`).

Besides what any LeRobot dataset has (video frames, 9-d state, actions, rewards, success, the task), every
frame stores the full MuJoCo physics state as float64 (`sim.state`, not a camera), from which the offline
preset re-renders exact frames and segmentation masks; in the random layout the episode's furniture offset
follows it in the same vector (`hodor_sim.furniture`), so a re-rendered state shows the kitchen where it stood.
The privileged state that the oracle policy is handed (`hodor train --privileged`) and a camera must find out
is its own column, `sim.privileged` (`KitchenEnv.privileged_state`): the offset (zero in the fixed layout),
then the task's target site relative to the hand at that frame.
In the `ee` action space (`KitchenConfig.action_space`, `hodor_sim.end_effector`) the label is the expert's
end-effector target relative to the hand, (8,), executed by the expert's own Cartesian controller; an episode's
frames start after the reset's scripted move to the task's ready pose, and `sim.applied_action` stays the (9,) joint
velocity the env took.
Seeds, noise levels, the layout, the action space (with the executor's gains, posture and ready pose), the camera
and versions are written to `meta/hodor_sim.json`; an evaluation env built from it (`KitchenConfig.for_recording`)
has the recording's layout and action space.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hodor_pre.lerobot_io import quiet_video_logs, save_episode
from hodor_pre.simulators import PRIVILEGED_KEY, STATE_KEY
from hodor_schemas import HodorError

from . import SIM_META
from .end_effector import EE_ACTION_NAMES, EndEffectorKitchen, expert_actions, make_kitchen
from .experts import make_expert
from .kitchen import ACTION_DIM, ENV_ID, PRIVILEGED_SIZE, STATE_DIM, KitchenConfig, KitchenEnv
from .objects import TASK_TEXT

CAMERA_KEY = "observation.images.scene"
KITCHEN_FPS = 12
"""LeRobot wants an integer frame rate; the kitchen steps every 0.08 s (12.5 Hz)."""


@dataclass
class RecordConfig:
    ACTION_NOISE = 0.05  # not a field (no annotation)
    """Recording's action noise unless one is given (standard deviation, action units): how demonstrations vary."""

    kitchen: KitchenConfig
    """The env the demonstrations are recorded in: the task, image size, camera, initial-state and action noise,
    the layout and the base seed (attempt k starts from seed + k)."""
    episodes: int
    """Successful episodes to keep."""
    max_attempts: int | None = None
    """Give up after this many attempts (default: 3 x episodes + 5)."""
    video_crf: int = 20
    """AV1 quality; lower than lerobot's default 30 so the frames a policy is trained on stay close to the
    raw renders it sees online."""

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise HodorError("`episodes` must be at least 1")
        if not self.kitchen.render or self.kitchen.scene != "ind":
            raise HodorError("demonstrations are recorded with rendering on, in the default kitchen (scene ind)")
        if self.max_attempts is None:
            self.max_attempts = 3 * self.episodes + 5

    @classmethod
    def for_task(cls, task: str, episodes: int, max_attempts: int | None = None, **kitchen) -> "RecordConfig":
        """A recording of `task` in a `KitchenConfig` of the other `kitchen` fields, with ACTION_NOISE unless given."""
        return cls(KitchenConfig(task=task, **{"action_noise": cls.ACTION_NOISE, **kitchen}), episodes, max_attempts)


@dataclass
class RecordSummary:
    kept: int
    attempts: int
    seeds: list[int]
    steps: list[int]


def _features(image_size: int, state_size: int, action_space: str) -> dict:
    names = list(EE_ACTION_NAMES) if action_space == "ee" else [f"dq{i}" for i in range(ACTION_DIM)]
    return {
        CAMERA_KEY: {"dtype": "video", "shape": (image_size, image_size, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (STATE_DIM,), "names": [f"q{i}" for i in range(STATE_DIM)]},
        "action": {"dtype": "float32", "shape": (len(names),), "names": names},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
        "sim.applied_action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": None},
        STATE_KEY: {"dtype": "float64", "shape": (state_size,), "names": None},
        PRIVILEGED_KEY: {"dtype": "float32", "shape": (PRIVILEGED_SIZE,), "names": ["dx", "dy", "reach_x", "reach_y", "reach_z"]},
    }


def record(cfg: RecordConfig, out: str | Path, overwrite: bool = False, progress=None) -> RecordSummary:
    """Record `cfg.episodes` successful demonstrations into a new LeRobot dataset at `out`."""
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = Path(out)
    if out.exists():
        if not overwrite:
            raise HodorError(f"{out} already exists: choose another `out` or pass `overwrite`")
        shutil.rmtree(out)
    quiet_video_logs()
    kitchen = cfg.kitchen
    env = make_kitchen(kitchen)
    expert = env.script if isinstance(env, EndEffectorKitchen) else make_expert(kitchen.task, env)
    # Episodes are written to a scratch folder and moved into place at the end, so an interrupted
    # recording never leaves a dataset that looks complete.
    scratch = out.with_name(out.name + ".partial")
    shutil.rmtree(scratch, ignore_errors=True)
    dataset = LeRobotDataset.create(
        f"hodor/kitchen-{kitchen.task.replace(' ', '-')}", fps=KITCHEN_FPS, features=_features(kitchen.image_size, env.sim_state().size, kitchen.action_space),
        root=scratch, use_videos=True, rgb_encoder=RGBEncoderConfig(crf=cfg.video_crf),
    )
    summary = RecordSummary(kept=0, attempts=0, seeds=[], steps=[])
    try:
        while summary.kept < cfg.episodes and summary.attempts < cfg.max_attempts:
            seed = kitchen.seed + summary.attempts
            summary.attempts += 1
            frames = _rollout(env, expert, seed)
            if frames is not None:
                for frame in frames:
                    dataset.add_frame({**frame, "task": TASK_TEXT[kitchen.task]})
                save_episode(dataset)
                summary.kept += 1
                summary.seeds.append(seed)
                summary.steps.append(len(frames))
            if progress is not None:
                progress(summary)
        dataset.finalize()
    finally:
        env.close()
    if summary.kept < cfg.episodes:
        shutil.rmtree(scratch, ignore_errors=True)
        raise HodorError(
            f"the {kitchen.task} expert succeeded in {summary.kept} of {summary.attempts} attempts, fewer than the "
            f"{cfg.episodes} episodes asked for: lower `action_noise` or raise `max_attempts`"
        )
    meta = {
        "env": ENV_ID, "task": kitchen.task, "task_text": TASK_TEXT[kitchen.task], "camera_key": CAMERA_KEY,
        "camera": kitchen.camera.as_dict(), "image_size": kitchen.image_size, "seed": kitchen.seed, "init_noise": kitchen.init_noise,
        "action_noise": kitchen.action_noise, "layout": kitchen.layout, "layout_range": kitchen.layout_range, "video_crf": cfg.video_crf, "episode_seeds": summary.seeds,
        "episode_steps": summary.steps, "attempts": summary.attempts, "state_spec": "mjSTATE_PHYSICS" + ("+layout_offset" if kitchen.layout == "random" else ""),
        "fps": KITCHEN_FPS, "env_dt": env.dt,
        "controller": asdict(expert.controller.config), "action_space": kitchen.action_space, "versions": _versions(),
    }
    if isinstance(env, EndEffectorKitchen):
        meta["end_effector"] = {"ready": expert.ready, "posture": expert.posture}
    (scratch / SIM_META).write_text(json.dumps(meta, indent=2))
    scratch.rename(out)
    return summary


def _rollout(env: KitchenEnv, expert, seed: int) -> list[dict] | None:
    """One attempt; its frames if the task succeeded within the step cap, else None."""
    obs = env.reset(seed=seed)
    act = expert_actions(env, expert)
    frames = []
    while True:
        # Everything the frame observes is read before the step: the privileged state too, as evaluation hands it.
        state, privileged = env.sim_state(), env.privileged_state()
        action = act().astype(np.float32)
        next_obs, reward, success, info = env.step(action)
        frames.append({
            CAMERA_KEY: obs["image"], "observation.state": obs["state"], "action": action,
            "next.reward": np.array([reward], np.float32), "next.success": np.array([success]),
            "sim.applied_action": info["applied_action"], STATE_KEY: state, PRIVILEGED_KEY: privileged,
        })
        if success:
            return frames
        if info["truncated"]:
            return None
        obs = next_obs


def _versions() -> dict:
    from importlib.metadata import version

    return {pkg: version(pkg) for pkg in ("mujoco", "gymnasium-robotics", "lerobot")}
