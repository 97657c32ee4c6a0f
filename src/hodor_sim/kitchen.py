"""FrankaKitchen-v1 for one task, with seeded noise and one fixed camera.

`KitchenEnv` wraps `gymnasium.make("FrankaKitchen-v1", tasks_to_complete=[task])`. It adds
  * initial-state noise on the arm's joints, written into the env's initial joint positions
    before its reset (the env then starts from them exactly as it would from its own),
  * action noise added inside `step`, from a generator seeded with the episode seed,
  * observations `{"state": (9,) float32, "image": (H, W, 3) uint8}` rendered from one free
    camera that sees all five task objects,
  * the full physics state (`sim_state`), which `hodor_sim.rendering.restore_state` puts a model back
    into to re-render it (for example segmentation masks),
  * the privileged state (`privileged_state`): what the simulator knows and a camera must find out, the
    oracle policy's input,
  * a scene (`KitchenConfig.scene`): `ind`, the default kitchen, or one of the out-of-distribution
    variants of `hodor_sim.scenes` that change only what the task does not need,
  * a layout (`KitchenConfig.layout`): `fixed`, the kitchen where the model puts it, or `random`, the
    furniture moved relative to the robot by an offset drawn from each episode's seed (`hodor_sim.furniture`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import farama_notifications
import gymnasium as gym

# gymnasium-robotics prints a notice about the Adroit hand environments' rewards on import; this project
# uses only the kitchen, so the notice is dropped before the import that would print it.
farama_notifications.notifications.pop("gymnasium_robotics", None)

import gymnasium_robotics  # noqa: E402
import mujoco
import numpy as np
from gymnasium_robotics.envs.franka_kitchen.kitchen_env import BONUS_THRESH, OBS_ELEMENT_GOALS, OBS_ELEMENT_INDICES

from hodor_schemas import HodorError

from .furniture import DEFAULT_RANGE, LAYOUT_SIZE, apply_offset, check_layout, move_loose_bodies, sample_offset, with_offset
from .rendering import CameraConfig, get_state, make_renderer, restore_state
from .scenes import apply_scene, check_scene

gym.register_envs(gymnasium_robotics)

ENV_ID = "FrankaKitchen-v1"
"""The gymnasium-robotics env, and the `env` name kitchen recordings give (their simulator's entry-point name)."""

TASKS = ("microwave", "slide cabinet", "hinge cabinet", "light switch", "bottom burner")

TARGET_SITES = {"microwave": "microhandle_site", "slide cabinet": "slide_site", "hinge cabinet": "hinge_site2",
                "light switch": "light_site", "bottom burner": "knob2_site"}
"""The site on each task's object that the hand has to reach: its handle, knob or switch."""
EE_SITE = "end_effector"
"""The hand's site, between the fingers (the point the experts' Cartesian controller moves)."""
REACH_SIZE = 3
PRIVILEGED_SIZE = LAYOUT_SIZE + REACH_SIZE
"""Width of `KitchenEnv.privileged_state`: the furniture offset, then the task's target site relative to the hand."""

ARM_DOF = 7
STATE_DIM = 9  # 7 arm joint positions + 2 finger positions
ACTION_DIM = 9  # joint velocities in [-1, 1], arm then fingers
ACTION_LOW, ACTION_HIGH = -1.0, 1.0
ACTION_SPACES = ("joint", "ee")
"""What a kitchen's `step` takes (`KitchenConfig.action_space`): `joint`, the env's own (ACTION_DIM,) joint
velocities; `ee`, an end-effector target relative to the hand (`hodor_sim.end_effector`)."""

# Step caps per task: about 1.5 times the longest expert episode measured over 40 seeds
# with action noise 0.1 (scripts/experiments/expert_check.py: 132, 72, 166, 54 and 103 steps), so that
# a policy may be somewhat slower than its demonstrations.
DEFAULT_MAX_STEPS = {
    "microwave": 200,
    "slide cabinet": 120,
    "hinge cabinet": 250,
    "light switch": 100,
    "bottom burner": 150,
}


@dataclass
class KitchenConfig:
    """Settings of one `KitchenEnv`.

    Attributes:
        task: one of `TASKS` (the env's own task names).
        image_size: side of the square rendered image, pixels.
        camera: the fixed camera all images are rendered from.
        render: render an image on every observation; off for fast expert checks.
        init_noise: half-width (rad) of the uniform noise added to the 7 arm joints'
            initial positions. 0.05 is the value used both for recording and evaluation.
        action_noise: standard deviation of Gaussian noise added to every action inside
            `step` (action units, clipped to [-1, 1] afterwards). Recording uses 0.05-0.1 to
            vary demonstrations; evaluation uses 0.
        max_steps: step cap of an episode; None picks `DEFAULT_MAX_STEPS[task]`.
        seed: base seed; `reset(None)` uses seed, seed + 1, ... for successive episodes.
        robot_noise_ratio: the env's own observation noise on the robot joints (its default;
            the env also builds its position-servo targets from these observations).
        scene: `ind` (the default kitchen, used for recording) or an out-of-distribution
            variant of `hodor_sim.scenes.SCENES`; the task object is the same in all of them.
        layout: `fixed` (every episode in the model's kitchen) or `random` (the furniture and the kettle
            moved in the counter plane by an offset drawn from the episode seed; `hodor_sim.furniture`).
        layout_range: half-width (m) of the random layout's offset in x and y; unused by `fixed`.
        action_space: one of `ACTION_SPACES`. `ee` kitchens are built by `hodor_sim.end_effector.make_kitchen`:
            their reset ends with the task's scripted move to its ready pose, and `step` takes the (8,) target
            a Cartesian controller executes.
    """

    task: str = "microwave"
    image_size: int = 224
    camera: CameraConfig = field(default_factory=CameraConfig)
    render: bool = True
    init_noise: float = 0.05
    action_noise: float = 0.0
    max_steps: int | None = None
    seed: int = 0
    robot_noise_ratio: float = 0.01
    scene: str = "ind"
    layout: str = "fixed"
    layout_range: float = DEFAULT_RANGE
    action_space: str = "joint"

    def as_dict(self) -> dict:
        """Plain data for dataset metadata."""
        return {**asdict(self), "camera": self.camera.as_dict()}

    @classmethod
    def for_recording(cls, sim: dict, task: str, scene: str = "ind") -> "KitchenConfig":
        """An evaluation env (rendering, no action noise) with the camera, image size, initial-state noise, layout
        and action space of a recording: `sim` is the `simulator` record a cache and its checkpoints carry (one
        written before layouts existed has none: the fixed layout; before action spaces, none: joint velocities)."""
        return cls(task=task, scene=scene, image_size=sim["image_size"], camera=CameraConfig.from_dict(sim["camera"]),
                   render=True, init_noise=sim["init_noise"], action_noise=0.0, layout=sim.get("layout", "fixed"),
                   layout_range=sim.get("layout_range", DEFAULT_RANGE), action_space=recorded_action_space(sim))

    def __post_init__(self) -> None:
        check_task(self.task)
        check_scene(self.scene)
        check_layout(self.layout)
        if self.action_space not in ACTION_SPACES:
            raise HodorError(f"unknown action space {self.action_space!r}: choose {' or '.join(ACTION_SPACES)}")
        if isinstance(self.camera, dict):
            self.camera = CameraConfig.from_dict(self.camera)
        if self.image_size <= 0:
            raise HodorError(f"`image_size` {self.image_size} must be positive")
        if self.init_noise < 0 or self.action_noise < 0 or self.robot_noise_ratio < 0:
            raise HodorError("`init_noise` and `action_noise` must be 0 or more")
        if self.layout_range < 0:
            raise HodorError(f"`layout_range` {self.layout_range} must be 0 or more")
        if self.max_steps is None:
            self.max_steps = DEFAULT_MAX_STEPS[self.task]
        if self.max_steps <= 0:
            raise HodorError(f"`max_steps` {self.max_steps} must be positive")


def recorded_action_space(sim: dict) -> str:
    """The action space of a recording's `simulator` record; one made before action spaces holds joint velocities."""
    return sim.get("action_space", "joint")


def episode_streams(seed: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """The (initial state, action noise, layout) generators of the episode `seed` (`KitchenEnv.reset`)."""
    init, action, layout = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
    return init, action, layout


def check_task(name: str) -> str:
    """`name` if it is a kitchen task, else a one-line HodorError listing them."""
    if name not in TASKS:
        raise HodorError(f"unknown task {name!r}: choose one of {', '.join(TASKS)}")
    return name


def task_success(task: str, data: mujoco.MjData) -> bool:
    """The env's completion test: the task's joints within BONUS_THRESH (norm) of the goal."""
    achieved = data.qpos[OBS_ELEMENT_INDICES[task]]
    return bool(np.linalg.norm(achieved - OBS_ELEMENT_GOALS[task]) < BONUS_THRESH)


class KitchenEnv:
    """One FrankaKitchen-v1 task with seeded initial-state and action noise.

    `reset(seed)` returns an observation, `step(action)` returns
    `(obs, reward, success, info)`; `info["truncated"]` turns true at `config.max_steps`.
    """

    action_space = "joint"
    """The `KitchenConfig.action_space` this class steps in (`hodor_sim.end_effector.EndEffectorKitchen`: `ee`)."""

    def __init__(self, config: KitchenConfig | None = None, **overrides) -> None:
        if config is None:
            config = KitchenConfig(**overrides)
        elif overrides:
            raise TypeError("pass either a KitchenConfig or keyword overrides, not both")
        if config.action_space != self.action_space:
            raise HodorError(f"a {type(self).__name__} steps in the {self.action_space} action space, the config asks for "
                             f"{config.action_space}: build the kitchen with hodor_sim.end_effector.make_kitchen")
        self.config = config
        # The env's own termination and time limit are off: success and the step cap are
        # decided here so that an episode can be judged and cut the same way everywhere.
        self._env = gym.make(
            ENV_ID,
            tasks_to_complete=[config.task],
            terminate_on_tasks_completed=False,
            remove_task_when_completed=False,
            robot_noise_ratio=config.robot_noise_ratio,
            max_episode_steps=config.max_steps,
            disable_env_checker=True,
        )
        self._robot = self._env.unwrapped.robot_env
        # The scene's object poses join the env's initial joint positions, which every reset
        # starts from; its colours go into this env's own model (`ind` changes neither).
        self._nominal_qpos = apply_scene(config.scene, config.task, self.model, self._robot.init_qpos)
        # Noisy start poses are clipped to the joint ranges, widened to include the nominal
        # pose: the env's own start has joint 2 slightly beyond its range.
        lo, hi = self.model.jnt_range[:ARM_DOF].T
        self._init_low = np.minimum(lo, self._nominal_qpos[:ARM_DOF])
        self._init_high = np.maximum(hi, self._nominal_qpos[:ARM_DOF])
        self._renderer = make_renderer(self.model, config.image_size) if config.render else None
        # Frames are drawn from a copy of the state put through restore_state: after a step
        # the env's own kinematics lag its joint positions by one substep, and a frame must
        # match what re-rendering the stored state gives. Recomputing them in the env's own
        # data instead would perturb the simulation (the solver's warm start).
        self._render_data = mujoco.MjData(self.model)
        self._camera = config.camera.to_mjv()
        self._action_rng = np.random.default_rng(config.seed)
        self._episodes = 0
        self.steps = 0
        self.episode_seed: int | None = None
        self.offset = np.zeros(2)
        """The current episode's furniture offset (m, x and y); zero in the fixed layout."""

    @property
    def task(self) -> str:
        return self.config.task

    @property
    def model(self) -> mujoco.MjModel:
        return self._env.unwrapped.model

    @property
    def data(self) -> mujoco.MjData:
        return self._env.unwrapped.data

    @property
    def dt(self) -> float:
        """Seconds of simulation per step (the env's frame skip times the timestep)."""
        return float(self._robot.dt)

    @property
    def success(self) -> bool:
        return task_success(self.task, self.data)

    @property
    def joint_bounds(self) -> np.ndarray:
        """(9, 2) position bounds the env clips its servo targets to."""
        return self._robot.robot_pos_bound[:STATE_DIM].copy()

    def reset(self, seed: int | None = None) -> dict:
        """Start an episode. The seed fixes the initial-state noise, the action noise, the env's
        observation noise and, in the random layout, the furniture's offset; None takes `config.seed`
        plus the number of resets so far."""
        if seed is None:
            seed = self.config.seed + self._episodes
        self._episodes += 1
        self.episode_seed = int(seed)
        # A third stream for the layout leaves the first two, hence fixed-layout episodes, as they were.
        init_rng, action_rng, layout_rng = episode_streams(self.episode_seed)
        self._action_rng = action_rng
        qpos = self._nominal_qpos.copy()
        noise = init_rng.uniform(-1.0, 1.0, ARM_DOF) * self.config.init_noise
        qpos[:ARM_DOF] = np.clip(qpos[:ARM_DOF] + noise, self._init_low, self._init_high)
        if self.config.layout == "random":
            self.offset = sample_offset(layout_rng, self.config.layout_range)
            apply_offset(self.model, self.offset)
            move_loose_bodies(self.model, qpos, self.offset)
        # The env's reset copies init_qpos into the simulation; writing it here, before the
        # reset, makes the noisy pose the env's own starting state.
        self._robot.init_qpos[:] = qpos
        env_obs, _ = self._env.reset(seed=self.episode_seed)
        self.steps = 0
        return self._observation(env_obs)

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, dict]:
        """Apply a (9,) action in [-1, 1] (plus the configured action noise) for one env step.

        Returns the observation, the env's reward (1 while the task is complete), whether the
        task is complete, and the env's info with `steps`, `truncated` and `applied_action`
        (the action after noise and clipping).
        """
        action = np.asarray(action, dtype=np.float64).reshape(ACTION_DIM)
        if self.config.action_noise > 0:
            action = action + self._action_rng.normal(0.0, self.config.action_noise, ACTION_DIM)
        action = np.clip(action, ACTION_LOW, ACTION_HIGH)
        env_obs, reward, _, _, env_info = self._env.step(action)
        self.steps += 1
        success = self.success
        info = {
            **env_info,
            "steps": self.steps,
            "truncated": self.steps >= self.config.max_steps,
            "applied_action": action.astype(np.float32),
        }
        return self._observation(env_obs), float(reward), success, info

    def sim_state(self) -> np.ndarray:
        """The stored state (float64): the full physics state (layout `rendering.STATE_SPEC`), followed in the
        random layout by the episode's furniture offset (`hodor_sim.furniture`); see `restore_state`."""
        physics = get_state(self.model, self.data)
        return with_offset(physics, self.offset) if self.config.layout == "random" else physics

    def privileged_state(self) -> np.ndarray:
        """(PRIVILEGED_SIZE,) float32: the episode's furniture offset (m, x and y; zero in the fixed layout), then
        the task's target site (`TARGET_SITES`) relative to the hand's site (m, world x, y and z) at this step.

        The oracle's input. The offset alone holds the same knowledge, but leaves the policy to find the hand
        through the arm's kinematics; relative to the hand, it reads how far a reach still has to go in the
        frame the reach is made in. On the bottom burner that lifted the oracle from 0.81 to 0.90 over four
        training seeds (docs/results.md, the regime), where its failures had stopped 3-4 cm short of the knob.
        """
        reach = self.data.site(TARGET_SITES[self.task]).xpos - self.data.site(EE_SITE).xpos
        return np.concatenate([self.offset, reach]).astype(np.float32)

    def render(self) -> np.ndarray:
        """(H, W, 3) uint8 image of the current state from the configured camera."""
        if self._renderer is None:
            raise RuntimeError("rendering is off (KitchenConfig.render=False)")
        restore_state(self.model, self._render_data, self.sim_state())
        self._renderer.update_scene(self._render_data, self._camera)
        return self._renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._env.close()

    def __enter__(self) -> KitchenEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _observation(self, env_obs: dict) -> dict:
        # The env's robot observation (joint positions with its small observation noise)
        # is the proprioceptive state a policy sees.
        obs = {"state": np.asarray(env_obs["observation"][:STATE_DIM], dtype=np.float32)}
        if self._renderer is not None:
            obs["image"] = self.render()
        return obs
