"""`KitchenGymEnv`: hodor_sim's KitchenEnv as the gymnasium env lerobot-eval steps, episode for episode the
episodes of `hodor eval` (hodor_bench.evaluate.evaluate).

An episode starts from the seed it is reset with (lerobot-eval resets the episodes of one run with seed,
seed + 1, ...), ends at the task's first success (`terminated`, from the kitchen's own completion test) or at the
step cap (`truncated`), and reports success as `info["is_success"]`, which lerobot-eval reads. Observations are
what LeRobot's `preprocess_observation` turns into a policy's inputs: `agent_pos`, the (9,) joint state, becomes
`observation.state`; `pixels[name]`, the (H, W, 3) uint8 frame of the recording's camera, becomes
`observation.images.<name>` (3, H, W) in [0, 1].
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hodor_sim.end_effector import action_dim, make_kitchen
from hodor_sim.kitchen import ACTION_HIGH, ACTION_LOW, STATE_DIM, KitchenConfig


class KitchenGymEnv(gym.Env):
    """One kitchen task; `config` renders, so that the frames a policy or a video needs exist."""

    def __init__(self, config: KitchenConfig, max_steps: int, task_text: str, camera: str, fps: int) -> None:
        """max_steps: the step cap; task_text: the task's text a policy is given; camera: the name of its frames
        under `pixels`; fps: the frame rate of lerobot-eval's videos."""
        self.kitchen = make_kitchen(config)
        self.camera = camera
        # lerobot-eval reads these attributes of its sub-envs: the step cap of its rollout loop, the task's text.
        self._max_episode_steps = max_steps
        self.task = config.task
        self.task_description = task_text
        self.metadata = {"render_modes": ["rgb_array"], "render_fps": fps}
        self.render_mode = "rgb_array"
        size = (config.image_size, config.image_size, 3)
        self.observation_space = spaces.Dict({
            "agent_pos": spaces.Box(-np.inf, np.inf, (STATE_DIM,), np.float32),
            "pixels": spaces.Dict({camera: spaces.Box(0, 255, size, np.uint8)}),
        })
        # End-effector targets (`hodor_sim.end_effector`) are relative poses and openings, not bounded velocities.
        bound = (-np.inf, np.inf) if config.action_space == "ee" else (ACTION_LOW, ACTION_HIGH)
        self.action_space = spaces.Box(*bound, (action_dim(config.action_space),), np.float32)
        self._frame: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Start an episode from `seed` (None: the kitchen's next seed, as in gymnasium's autoreset)."""
        super().reset(seed=seed)
        return self._observation(self.kitchen.reset(seed=seed)), {"is_success": False}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        obs, reward, success, _ = self.kitchen.step(action)
        truncated = not success and self.kitchen.steps >= self._max_episode_steps
        return self._observation(obs), reward, success, truncated, {"is_success": success}

    def render(self) -> np.ndarray:
        """The current (H, W, 3) frame."""
        return self._frame

    def close(self) -> None:
        self.kitchen.close()

    def _observation(self, obs: dict) -> dict:
        self._frame = obs["image"]
        return {"agent_pos": obs["state"], "pixels": {self.camera: obs["image"]}}
