"""Closed-loop evaluation in the kitchen: a policy (through the online encoder) or the scripted expert.

Episode i starts from seed `seed + i`, so a policy and the expert evaluated with the same seed start from
the same initial states. No action noise is added. An episode ends at the task's first success or at its
step cap: `CAP_FACTOR` times the expert's mean episode length on that task (measured with
scripts/experiments/expert_check.py, seeds 5-14, no action noise), so a policy gets twice the time the expert needs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from hodor_pre.replay import STATE_KEY
from hodor_pre.viewers.video import write_mp4

from hodor_sim.experts import make_expert
from hodor_sim.kitchen import KitchenConfig, KitchenEnv, task_success

EXPERT_STEPS = {"microwave": 82, "slide cabinet": 57, "hinge cabinet": 93, "light switch": 41, "bottom burner": 75}
"""Mean expert episode length per task (steps, no action noise)."""
CAP_FACTOR = 2.0


def step_cap(task: str) -> int:
    return math.ceil(CAP_FACTOR * EXPERT_STEPS[task])


class Agent(Protocol):
    def reset(self, obs: dict, env: KitchenEnv) -> None: ...

    def act(self, obs: dict, env: KitchenEnv) -> np.ndarray: ...


class ExpertAgent:
    """The scripted expert of `task` (default: the env's task), without action noise."""

    def __init__(self, env: KitchenEnv, task: str | None = None):
        self.expert = make_expert(task or env.task, env)

    def reset(self, obs, env):
        self.expert.reset()

    def act(self, obs, env):
        return self.expert.act(obs)


class PolicyAgent:
    """A HodorPolicy reading the slot trees the online encoder builds from each rendered frame, and the joint
    state; without an encoder (a policy that reads no camera) it reads the joint state alone. An oracle is also
    handed the episode's furniture offset, the privileged state its recording stored."""

    def __init__(self, policy, encoder, task_text: str):
        self.policy, self.encoder, self.task_text = policy, encoder, task_text
        self.trees = None

    def _extras(self, env: KitchenEnv) -> dict:
        return {STATE_KEY: env.sim_state()}

    def reset(self, obs, env):
        self.policy.reset()
        if self.encoder is not None:
            self.trees = self.encoder.reset(obs["image"], self.task_text, self._extras(env))

    def act(self, obs, env):
        if self.trees is None and self.encoder is not None:
            self.trees = self.encoder.step(obs["image"], self._extras(env))
        privileged = env.offset if self.policy.config.privileged_dim else None
        action = self.policy.select_action(self.trees, obs["state"], privileged)
        self.trees = None  # the next call encodes the next frame
        return action


@dataclass
class EpisodeResult:
    seed: int
    success: bool
    steps: int


@dataclass
class EvalResult:
    task: str
    scene: str
    layout: str
    layout_range: float
    seed: int
    episodes: int
    successes: int
    success_rate: float
    max_steps: int
    per_episode: list[EpisodeResult] = field(default_factory=list)
    wall_time_s: float = 0.0

    def as_dict(self) -> dict:
        out = {k: v for k, v in self.__dict__.items() if k != "per_episode"}
        out["per_episode"] = [e.__dict__ for e in self.per_episode]
        return out


def evaluate(
    make_agent, env_config: KitchenConfig, episodes: int, seed: int, max_steps: int | None = None,
    video_dir: str | Path | None = None, progress=None,
) -> EvalResult:
    """Run `episodes` episodes; `make_agent(env)` builds the agent once the env exists. A video renders the
    frames even where the agent needs none."""
    cap = max_steps or step_cap(env_config.task)
    env = KitchenEnv(replace(env_config, render=True) if video_dir else env_config)
    agent = make_agent(env)
    result = EvalResult(task=env_config.task, scene=env_config.scene, layout=env_config.layout,
                        layout_range=env_config.layout_range, seed=seed, episodes=episodes, successes=0,
                        success_rate=0.0, max_steps=cap)
    start = time.perf_counter()
    try:
        for i in range(episodes):
            obs = env.reset(seed=seed + i)
            agent.reset(obs, env)
            frames = [obs["image"]] if video_dir else None
            success, steps = False, 0
            while not success and steps < cap:
                obs, _, success, _ = env.step(agent.act(obs, env))
                steps += 1
                if frames is not None:
                    frames.append(obs["image"])
            result.per_episode.append(EpisodeResult(seed=seed + i, success=bool(success), steps=steps))
            result.successes += int(success)
            if frames is not None:
                write_mp4(Path(video_dir) / f"episode-{i:03d}-seed-{seed + i}-{'success' if success else 'failure'}.mp4", frames, fps=12)
            if progress is not None:
                progress(result)
    finally:
        env.close()
    result.success_rate = result.successes / episodes
    result.wall_time_s = time.perf_counter() - start
    return result


@dataclass
class ChainResult:
    tasks: list[str]
    seed: int
    episodes: int
    completed: list[int] = field(default_factory=list)
    """Per episode, how many tasks of the chain were done in order before one failed (or all were)."""
    wall_time_s: float = 0.0

    def as_dict(self) -> dict:
        n = len(self.tasks)
        return {
            "tasks": self.tasks, "seed": self.seed, "episodes": self.episodes, "completed": self.completed,
            "mean_completed": sum(self.completed) / max(1, len(self.completed)),
            "reached": {f"{i}": sum(c >= i for c in self.completed) / max(1, len(self.completed)) for i in range(1, n + 1)},
            "wall_time_s": self.wall_time_s,
        }


def evaluate_chain(make_agents, tasks: list[str], env_config: KitchenConfig, episodes: int, seed: int, progress=None) -> ChainResult:
    """Zero-shot chaining: agent i (made for tasks[i]) runs from wherever agent i-1 left the scene, until its
    task succeeds or its step cap; the episode ends at the first failure. `make_agents(env)` returns the agents."""
    env = KitchenEnv(env_config)
    agents = make_agents(env)
    result = ChainResult(tasks=list(tasks), seed=seed, episodes=episodes)
    start = time.perf_counter()
    try:
        for i in range(episodes):
            obs = env.reset(seed=seed + i)
            done = 0
            for task, agent in zip(tasks, agents):
                agent.reset(obs, env)
                success, steps = task_success(task, env.data), 0
                while not success and steps < step_cap(task):
                    obs, *_ = env.step(agent.act(obs, env))
                    success, steps = task_success(task, env.data), steps + 1
                if not success:
                    break
                done += 1
            result.completed.append(done)
            if progress is not None:
                progress(result)
    finally:
        env.close()
    result.wall_time_s = time.perf_counter() - start
    return result
