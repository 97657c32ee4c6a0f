"""`HodorKitchenEnv`, what `--env.type=hodor_kitchen` takes: the kitchen `hodor eval` evaluates a checkpoint in.

`hodor eval` lays the kitchen out as the checkpoint's recording was (its camera, image size, initial-state noise,
layout and layout range, and the action space its labels are in, from the `simulator` record the checkpoint's encoder record carries), caps every
episode at twice the expert's mean length, and starts episode i from seed + i. This config reads the same record
from the checkpoint (by default lerobot-eval's --policy.path), so that
`lerobot-eval --policy.path=P --env.type=hodor_kitchen --env.task=T --seed=S` runs the episodes of
`hodor eval --checkpoint P --task T --seed S`: lerobot-eval seeds episode i of a run with seed + i too
(`eval_policy`: batch b of n envs takes seeds seed + b n, ..., seed + b n + n - 1).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature, parser
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from hodor_schemas import EncoderRecord, HodorError
from hodor_schemas.files import read_json
from hodor_bench.evaluate import step_cap
from hodor_sim.end_effector import action_dim
from hodor_sim.kitchen import STATE_DIM, KitchenConfig, check_task
from hodor_sim.objects import TASK_TEXT
from hodor_train.checkpoint import CONFIG_NAME, DAMAGED, resolve_checkpoint

from .gym_env import KitchenGymEnv

NO_CHECKPOINT = ("--env.type=hodor_kitchen lays the kitchen out as the policy's recording was: pass --policy.path=CHECKPOINT "
                 "(or --env.checkpoint=CHECKPOINT)")


@EnvConfig.register_subclass("hodor_kitchen")
@dataclass
class HodorKitchenEnv(EnvConfig):
    task: str | None = None
    """The kitchen task: microwave, slide cabinet, hinge cabinet, light switch or bottom burner; default: the one the
    checkpoint was trained on."""
    checkpoint: str | None = None
    """The checkpoint whose recording sets the camera, image size, noise and layout; default: --policy.path."""
    scene: str = "ind"
    """ind, or an out-of-distribution variant (kettle-moved, doors-open, recolored, distractors-combined), as
    `hodor eval --scene`."""
    layout: str | None = None
    """fixed or random furniture placement; default: the recording's (`hodor eval --layout`)."""
    layout_range: float | None = None
    """Random layout: the furniture offset's half-width in x and y, m; default: the recording's."""
    max_steps: int | None = None
    """Step cap; default: twice the expert's mean episode length on the task (`hodor eval --max-steps`)."""

    def __post_init__(self) -> None:
        checkpoint = self.checkpoint or parser.get_path_arg("policy")
        if not checkpoint:
            raise HodorError(NO_CHECKPOINT)
        self.checkpoint = str(checkpoint)
        sim = recording_of(self.checkpoint)
        self.task = check_task(self.task or sim["task"])
        given = {k: v for k, v in (("layout", self.layout), ("layout_range", self.layout_range)) if v is not None}
        self.kitchen = replace(KitchenConfig.for_recording(sim, self.task, self.scene), **given)
        self.max_steps = self.max_steps or step_cap(self.task)
        if self.max_steps < 1:
            raise HodorError(f"--env.max_steps {self.max_steps} must be at least 1")
        self.camera = sim["camera_key"].rsplit(".", 1)[-1]
        self.fps = sim.get("fps", self.fps)
        size = self.kitchen.image_size
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(action_dim(self.kitchen.action_space),)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
            f"pixels/{self.camera}": PolicyFeature(type=FeatureType.VISUAL, shape=(size, size, 3)),
        }
        self.features_map = {ACTION: ACTION, "agent_pos": OBS_STATE, f"pixels/{self.camera}": f"{OBS_IMAGES}.{self.camera}"}

    @property
    def gym_kwargs(self) -> dict:
        """KitchenGymEnv's arguments."""
        return {"config": self.kitchen, "max_steps": self.max_steps, "task_text": TASK_TEXT[self.task], "camera": self.camera,
                "fps": self.fps}

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """{"hodor_kitchen": {0: n_envs kitchens}}; asynchronous ones run in processes of their own."""
        from functools import partial

        from gymnasium.vector import AutoresetMode

        make = partial(KitchenGymEnv, **self.gym_kwargs)
        if use_async_envs and n_envs > 1:
            envs = gym.vector.AsyncVectorEnv([make] * n_envs, autoreset_mode=AutoresetMode.SAME_STEP, context="forkserver")
        else:
            envs = gym.vector.SyncVectorEnv([make] * n_envs, autoreset_mode=AutoresetMode.SAME_STEP)
        return {self.type: {0: envs}}


def recording_of(checkpoint: str) -> dict:
    """The `simulator` record of the recording a checkpoint (of hodor train or lerobot-train) was trained on."""
    meta = read_json(resolve_checkpoint(checkpoint) / CONFIG_NAME, DAMAGED)
    sim = EncoderRecord.from_dict(meta.get("encoder") or {}).simulator
    if not sim:
        raise HodorError(f"{checkpoint} was not trained on a simulator recording: the kitchen needs one made by `hodor sim record`")
    return sim
