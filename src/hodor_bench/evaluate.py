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

from hodor_pre.simulators import STATE_KEY
from hodor_pre.viewers.video import write_mp4
from hodor_schemas import HodorError, SlotTree

from hodor_sim.end_effector import EndEffectorKitchen, expert_actions, make_kitchen
from hodor_sim.experts import make_expert
from hodor_sim.kitchen import KitchenConfig, KitchenEnv, task_success

EXPERT_STEPS = {"microwave": 82, "slide cabinet": 57, "hinge cabinet": 93, "light switch": 41, "bottom burner": 75}
"""Mean expert episode length per task (steps, no action noise)."""
CAP_FACTOR = 2.0


def step_cap(task: str) -> int:
    return math.ceil(CAP_FACTOR * EXPERT_STEPS[task])


class Agent(Protocol):
    """Acts in one or more environments stepped in lockstep, each named by its slot."""

    def reset(self, slot: int, obs: dict, env: KitchenEnv) -> None:
        """Environment `slot` starts an episode at `obs`."""

    def act(self, slots: list[int], obs: list[dict], envs: list[KitchenEnv]) -> np.ndarray:
        """(B, A): the actions of the B environments `slots`, given their observations."""


class ExpertAgent:
    """The scripted expert of `task` (default: each env's task), without action noise; one per environment. In an
    end-effector kitchen it is the kitchen's own script, which the reset moved to the ready pose (`task` must then
    be the kitchen's)."""

    def __init__(self, task: str | None = None):
        self.task = task
        self.experts: dict[int, object] = {}
        self._actions: dict[int, object] = {}  # slot -> its episode's next action (end_effector.expert_actions)

    def reset(self, slot, obs, env):
        end_effector = isinstance(env, EndEffectorKitchen)
        if end_effector and self.task not in (None, env.task):
            raise HodorError(f"the {self.task} expert cannot act in an end-effector {env.task} kitchen: its script is the kitchen's task's")
        if not end_effector and slot not in self.experts:
            self.experts[slot] = make_expert(self.task or env.task, env)
        self._actions[slot] = expert_actions(env, self.experts.get(slot))

    def act(self, slots, obs, envs):
        return np.stack([self._actions[slot]() for slot in slots])


class PolicyAgent:
    """A SlotTreePolicy reading the slot trees the online encoder builds from each rendered frame, and the joint
    state; without an encoder (a policy that reads no camera) it reads the joint state alone. An oracle is also
    handed the kitchen's privileged state (`KitchenEnv.privileged_state`), as its recording stored it. The
    environments stepped together share one encoder call and one policy call per step."""

    def __init__(self, policy, encoder, task_text: str):
        self.policy, self.encoder, self.task_text = policy, encoder, task_text
        self._starting: set[int] = set()  # slots whose next frame is their episode's first

    def reset(self, slot, obs, env):
        self.policy.reset([slot])
        self._starting.add(slot)

    def act(self, slots, obs, envs):
        trees = None
        if self.encoder is not None:
            tasks = [self.task_text if slot in self._starting else None for slot in slots]
            per_env = self.encoder.encode(np.stack([o["image"] for o in obs]), tasks, [{STATE_KEY: env.sim_state()} for env in envs], slots)
            trees = {cam: SlotTree.stack([t[cam] for t in per_env]) for cam in per_env[0]}  # fields (B, ...)
        self._starting.difference_update(slots)
        state = np.stack([o["state"] for o in obs])  # (B, S)
        privileged = self.privileged(envs) if self.policy.config.privileged_dim else None  # (B, E)
        return self.policy.select_action(trees, state, privileged, envs=slots)  # (B, A)

    def privileged(self, envs) -> np.ndarray:
        """(B, PRIVILEGED_SIZE) what an oracle is handed at this step: each kitchen's `privileged_state`."""
        return np.stack([env.privileged_state() for env in envs])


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
    action_space: str = "joint"
    """The kitchen's (`KitchenConfig.action_space`): what the agent's actions were."""

    def as_dict(self) -> dict:
        out = {k: v for k, v in self.__dict__.items() if k != "per_episode"}
        out["per_episode"] = [e.__dict__ for e in self.per_episode]
        return out


def evaluate(
    make_agent, env_config: KitchenConfig, episodes: int, seed: int, max_steps: int | None = None,
    video_dir: str | Path | None = None, progress=None, num_envs: int = 1,
) -> EvalResult:
    """Run `episodes` episodes, `num_envs` environments at a time in lockstep (one agent call per step for all
    of them; an environment whose episode ends starts the next one at once); `make_agent(env)` builds the agent
    once the first env exists. Episode i starts from seed + i whatever environment runs it, so the outcomes do
    not depend on num_envs, up to floating-point batching effects in the models. A video renders the frames
    even where the agent needs none. `progress(result)` after each episode, in the order they end."""
    cap = max_steps or step_cap(env_config.task)
    config = replace(env_config, render=True) if video_dir else env_config
    envs = [make_kitchen(config) for _ in range(max(1, min(num_envs, episodes)))]
    result = EvalResult(task=env_config.task, scene=env_config.scene, layout=env_config.layout,
                        layout_range=env_config.layout_range, seed=seed, episodes=episodes, successes=0,
                        success_rate=0.0, max_steps=cap, action_space=env_config.action_space)
    start = time.perf_counter()
    try:
        agent = make_agent(envs[0])
        obs: dict[int, dict] = {}
        running: dict[int, _Running] = {}  # slot -> its episode

        def begin(slot: int) -> None:
            i = len(result.per_episode) + len(running)
            obs[slot] = envs[slot].reset(seed=seed + i)
            agent.reset(slot, obs[slot], envs[slot])
            running[slot] = _Running(i, [obs[slot]["image"]] if video_dir else None)

        for slot in range(min(len(envs), episodes)):
            begin(slot)
        while running:
            slots = sorted(running)
            actions = agent.act(slots, [obs[slot] for slot in slots], [envs[slot] for slot in slots])
            for slot, action in zip(slots, actions):
                episode = running[slot]
                obs[slot], _, success, _ = envs[slot].step(action)
                episode.steps += 1
                if episode.frames is not None:
                    episode.frames.append(obs[slot]["image"])
                if not success and episode.steps < cap:
                    continue
                del running[slot]
                i = episode.index
                result.per_episode.append(EpisodeResult(seed=seed + i, success=bool(success), steps=episode.steps))
                result.successes += int(success)
                if episode.frames is not None:
                    write_mp4(Path(video_dir) / f"episode-{i:03d}-seed-{seed + i}-{'success' if success else 'failure'}.mp4", episode.frames, fps=12)
                if progress is not None:
                    progress(result)
                if len(result.per_episode) + len(running) < episodes:
                    begin(slot)
    finally:
        for env in envs:
            env.close()
    result.per_episode.sort(key=lambda e: e.seed)
    result.success_rate = result.successes / episodes
    result.wall_time_s = time.perf_counter() - start
    return result


@dataclass
class _Running:
    """An episode under way in one of `evaluate`'s environments."""

    index: int
    frames: list | None
    steps: int = 0


@dataclass
class ChainResult:
    tasks: list[str]
    seed: int
    episodes: int
    completed: list[int] = field(default_factory=list)
    """Per episode, how many tasks of the chain were done in order before one failed (or all were)."""
    steps: list[list[int]] = field(default_factory=list)
    """Per episode, the steps each task's agent acted, for the tasks it reached (the last at its step cap if it failed)."""
    wall_time_s: float = 0.0

    def as_dict(self) -> dict:
        n = len(self.tasks)
        return {
            "tasks": self.tasks, "seed": self.seed, "episodes": self.episodes, "completed": self.completed, "steps": self.steps,
            "mean_completed": sum(self.completed) / max(1, len(self.completed)),
            "reached": {f"{i}": sum(c >= i for c in self.completed) / max(1, len(self.completed)) for i in range(1, n + 1)},
            "wall_time_s": self.wall_time_s,
        }


def evaluate_chain(make_agents, tasks: list[str], env_config: KitchenConfig, episodes: int, seed: int, progress=None) -> ChainResult:
    """Zero-shot chaining: agent i (made for tasks[i]) runs from wherever agent i-1 left the scene, until its
    task succeeds or its step cap; the episode ends at the first failure. `make_agents(env)` returns the agents."""
    env = make_kitchen(env_config)
    agents = make_agents(env)
    result = ChainResult(tasks=list(tasks), seed=seed, episodes=episodes)
    start = time.perf_counter()
    try:
        for i in range(episodes):
            obs = env.reset(seed=seed + i)
            done, acted = 0, []
            for task, agent in zip(tasks, agents):
                agent.reset(0, obs, env)
                success, steps = task_success(task, env.data), 0
                while not success and steps < step_cap(task):
                    obs, *_ = env.step(agent.act([0], [obs], [env])[0])
                    success, steps = task_success(task, env.data), steps + 1
                acted.append(steps)
                if not success:
                    break
                done += 1
            result.completed.append(done)
            result.steps.append(acted)
            if progress is not None:
                progress(result)
    finally:
        env.close()
    result.wall_time_s = time.perf_counter() - start
    return result
