"""The `ee` action space (`KitchenConfig.action_space`): an end-effector target relative to the hand.

An action is (EE_ACTION_DIM,): the hand site's position target less its position (3, m, world frame), the rotation
vector that turns the hand into its orientation target (3, rad, world frame), and the two finger openings (2, m).
`EndEffectorExecutor` turns it into the kitchen's joint velocities with the task expert's own Cartesian controller
(its gains and its null-space posture), so that a demonstration labelled this way and a policy acting this way
are executed by the same controller.

Why (docs/results.md, the regime): a furniture offset shifts an end-effector target by the offset, where it
changes the joint velocities that reach it nonlinearly across the arm's configuration. With the bottom burner's
labels in this space its oracle went from 0.75 / 0.875 to 1.00 / 0.95 over two training seeds from 40 starts no
setting was chosen on; the microwave's fell (0.675 against 0.925) and the hinge cabinet's did not change, so the
bench records only the burner this way.

The task's scripted move to its `ready` pose (a fixed pose whatever the layout, reached in joint space so that
the arm lands on the inverse-kinematics branch its posture holds) is part of `EndEffectorKitchen.reset`, as a reset
to a home pose is on a real arm: its steps are neither recorded nor counted against the step cap, and a policy
acts from the pose it ends at. Cartesian control from the start pose instead leaves the microwave's arm on another
branch in 16 of 26 episodes.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np

from .experts import make_expert
from .experts.base import Command, JointCommand, ScriptedExpert
from .experts.controller import CartesianController, ControllerConfig, rotation_error
from .kitchen import ACTION_DIM, KitchenConfig, KitchenEnv

EE_ACTION_DIM = 8
EE_ACTION_NAMES = ("dx", "dy", "dz", "rx", "ry", "rz", "finger_left", "finger_right")


def action_dim(action_space: str) -> int:
    """Width of a kitchen action in `action_space` (`hodor_sim.kitchen.ACTION_SPACES`)."""
    return EE_ACTION_DIM if action_space == "ee" else ACTION_DIM


class EndEffectorExecutor:
    """Labels an expert's command as an (8,) end-effector action, and executes such an action on `env` as (9,)
    joint velocities through a Cartesian controller with `config`'s gains and the null-space `posture`."""

    def __init__(self, env: KitchenEnv, config: ControllerConfig, posture: tuple[float, ...] | None):
        self.env = env
        self.controller = CartesianController(env, config)
        self.posture = None if posture is None else np.asarray(posture)
        self._scratch = mujoco.MjData(env.model)  # forward kinematics of a joint-space target, off the env's data

    def reset(self) -> None:
        """Start an episode (clears the controller's integral term); call after the env's reset."""
        self.controller.reset()

    def label(self, command: Command | JointCommand) -> np.ndarray:
        """(8,) float32: the command as a target relative to the hand now; a joint-space command becomes the pose
        of the hand at its joints."""
        if isinstance(command, JointCommand):
            self._scratch.qpos[:] = self.env.data.qpos
            self._scratch.qpos[: len(command.joints)] = command.joints
            mujoco.mj_kinematics(self.env.model, self._scratch)
            site = self.controller.site_id
            position, rotation = self._scratch.site_xpos[site].copy(), self._scratch.site_xmat[site].reshape(3, 3).copy()
        else:
            position, rotation = command.position, command.rotation
        return np.concatenate([position - self.controller.position, rotation_error(rotation, self.controller.rotation),
                               command.fingers]).astype(np.float32)

    def action(self, label: np.ndarray) -> np.ndarray:
        """(8,) end-effector action -> (9,) joint velocities."""
        label = np.asarray(label, dtype=np.float64).reshape(EE_ACTION_DIM)
        turn, rotation = np.empty(4), np.empty(9)
        angle = float(np.linalg.norm(label[3:6]))
        mujoco.mju_axisAngle2Quat(turn, label[3:6] / angle if angle > 0 else np.array([1.0, 0.0, 0.0]), angle)
        mujoco.mju_quat2Mat(rotation, turn)
        target = rotation.reshape(3, 3) @ self.controller.rotation
        return self.controller.action(self.controller.position + label[:3], target, (float(label[6]), float(label[7])), self.posture)


class EndEffectorKitchen(KitchenEnv):
    """A kitchen whose `step` takes (8,) end-effector actions and whose `reset` ends at the task's ready pose.

    `script` is the task's scripted expert on this kitchen: its ready pose, posture and gains make the reset and
    the executor, and after a reset it stands at its first phase after `ready`, from where `expert_action` goes on.
    """

    action_space = "ee"

    def __init__(self, config: KitchenConfig) -> None:
        super().__init__(config)
        self.script = make_expert(config.task, self)
        self.executor = EndEffectorExecutor(self, self.script.controller.config, self.script.posture)

    def reset(self, seed: int | None = None) -> dict:
        obs = super().reset(seed)
        self.script.reset()
        # The move ends on its own criterion or timer (`READY_TOLERANCE`, `READY_MAX_STEPS`); the step on which the
        # script leaves it already executes its next phase's first command, as the expert's recording does.
        while self.script.phase == "ready":
            obs, *_ = super().step(self.script.act())
        self.steps = 0
        self.executor.reset()
        return obs

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, dict]:
        """Execute an (8,) end-effector action; `info["applied_action"]` is the (9,) joint velocity the env took."""
        return super().step(self.executor.action(action))

    def expert_action(self) -> np.ndarray:
        """(8,) the scripted expert's next action in this space (its script advanced by a step)."""
        return self.executor.label(self.script.next_command())


def expert_actions(env: KitchenEnv, expert: ScriptedExpert | None) -> Callable[[], np.ndarray]:
    """After `env.reset`: the scripted expert's next action, one call per step, in the kitchen's action space. An
    end-effector kitchen's own script, which its reset moved to the ready pose, labels it (`expert` is unused); in
    joint velocities `expert` starts its episode and acts itself (its script reads the simulator, not observations)."""
    if isinstance(env, EndEffectorKitchen):
        return env.expert_action
    expert.reset()
    return expert.act


def make_kitchen(config: KitchenConfig) -> KitchenEnv:
    """The kitchen of `config`, stepping in its action space."""
    return EndEffectorKitchen(config) if config.action_space == "ee" else KitchenEnv(config)
