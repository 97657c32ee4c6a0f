"""Phase machinery shared by the scripted experts."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from hodor_sim.experts.controller import CartesianController, ControllerConfig, rotation_error
from hodor_sim.kitchen import KitchenEnv

# The end-effector site sits this far behind the closed fingertips along the approach axis
# (the pads span -3 to +5 cm around it): fingertip targets are turned into site targets.
TIP_OFFSET = 0.045
FINGER_CLOSED = (0.0, 0.0)
# The joint-space move to `ready` only has to land on the right branch, not on the pose.
READY_TOLERANCE = 0.1  # rad, every joint
READY_MAX_STEPS = 40


@dataclass(frozen=True)
class Command:
    """One step's target for the controller.

    Attributes:
        position: end-effector site target, world frame (m).
        rotation: end-effector site orientation target (3x3, columns = site axes).
        fingers: opening of each finger (m; 0 closed, 0.04 fully open).
    """

    position: np.ndarray
    rotation: np.ndarray
    fingers: tuple[float, float]


@dataclass(frozen=True)
class JointCommand:
    """One step's joint-space target: a waypoint for the arm's 7 joints (rad)."""

    joints: np.ndarray
    fingers: tuple[float, float]


@dataclass(frozen=True)
class Phase:
    """A stretch of an expert's script.

    Attributes:
        name: shown in diagnostics (`ScriptedExpert.phase`).
        command: the target (Cartesian or joint-space), recomputed every step.
        done: ends the phase early once it returns true for the step's command.
        max_steps: ends the phase after this many steps in any case.
        retry: when it returns true, the script goes back to the phase named `retry_from`
            (for example to grasp again after losing a handle).
        retry_from: name of an earlier phase.
    """

    name: str
    command: Callable[[], Command | JointCommand]
    done: Callable[[Command | JointCommand], bool] | None = None
    max_steps: int = 10_000
    retry: Callable[[], bool] | None = None
    retry_from: str | None = None


class ScriptedExpert:
    """Runs a list of phases through one `CartesianController`.

    Subclasses set `task`, build their phases in `_phases`, and optionally set
      * `ready`: 7 arm joint angles the arm moves to in joint space before the first
        phase. Cartesian moves from the start pose follow whichever inverse-kinematics
        branch the Jacobian leads to, which differs across seeds and can end at a joint
        limit; starting from an IK solution of the first target fixes the branch.
      * `posture`: 7 joint angles the redundant degree of freedom is pulled towards during
        Cartesian phases, which keeps the arm on that branch.
      * `controller_config`: the controller's gains when none are given (ControllerConfig's by default).
    """

    task: ClassVar[str]
    ready: ClassVar[tuple[float, ...] | None] = None
    posture: ClassVar[tuple[float, ...] | None] = None
    controller_config: ClassVar[ControllerConfig] = ControllerConfig()

    def __init__(self, env: KitchenEnv, controller: ControllerConfig | None = None) -> None:
        # The script reads its own task's objects, whatever task the env scores, so experts chain.
        self.env = env
        self.controller = CartesianController(env, controller or self.controller_config)
        self._posture = None if self.posture is None else np.array(self.posture)
        self.phases = self._phases()
        if self.ready is not None:
            ready, first = np.array(self.ready), self.phases[0]
            self.phases.insert(0, Phase(
                "ready", lambda: JointCommand(ready, first.command().fingers),
                lambda c: self.reached(c, READY_TOLERANCE), READY_MAX_STEPS))
        self.reset()

    def _phases(self) -> list[Phase]:
        raise NotImplementedError

    def reset(self) -> None:
        """Start a new episode; call after `env.reset`."""
        self.controller.reset()
        self._index = 0
        self._steps_in_phase = 0
        self.phase_ends: list[tuple[str, str]] = []
        """(phase, how) for every phase the episode has left so far: `criterion` (its `done`), `timer` (its
        `max_steps`) or `retry` (back to `retry_from`). A phase left on its timer advanced on a step count the
        policy cannot see, which makes its labels depend on hidden state (docs/results.md, the regime)."""

    @property
    def phase(self) -> str:
        return self.phases[self._index].name

    def act(self, obs: dict | None = None) -> np.ndarray:
        """Next (9,) float32 action. The script reads the simulator, not `obs`."""
        command = self.next_command()
        if isinstance(command, JointCommand):
            return self.controller.joint_action(command.joints, command.fingers)
        return self.controller.action(
            command.position, command.rotation, command.fingers, self._posture
        )

    def next_command(self) -> Command | JointCommand:
        """This step's target, the script advanced by a step: what `act` turns into an action (and what another
        controller may execute instead)."""
        command = self._command()
        self._steps_in_phase += 1
        return command

    def _command(self) -> Command | JointCommand:
        phase = self.phases[self._index]
        if phase.retry is not None and phase.retry():
            self.phase_ends.append((phase.name, "retry"))
            self._index = [p.name for p in self.phases].index(phase.retry_from)
            self._steps_in_phase = 0
        while True:
            phase = self.phases[self._index]
            command = phase.command()
            last = self._index == len(self.phases) - 1
            timer = self._steps_in_phase >= phase.max_steps
            finished = timer or (phase.done is not None and phase.done(command))
            if last or not finished:
                return command
            self.phase_ends.append((phase.name, "timer" if timer else "criterion"))
            self._index += 1
            self._steps_in_phase = 0

    # Privileged simulator readings used by the scripts.

    def site(self, name: str) -> np.ndarray:
        return self.env.data.site(name).xpos.copy()

    def joint(self, name: str) -> float:
        return float(self.env.data.joint(name).qpos[0])

    def body_frame(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        body = self.env.data.body(name)
        return body.xpos.copy(), body.xmat.reshape(3, 3).copy()

    def ramp(self, value: float, rate: float) -> float:
        """`value` approached from 0 by `rate` per step of the current phase."""
        limit = rate * (self._steps_in_phase + 1)
        return float(np.clip(value, -limit, limit))

    def reached(
        self, command: Command | JointCommand, tolerance: float, turn_tolerance: float = np.inf
    ) -> bool:
        """Hand within `tolerance` (m) and `turn_tolerance` (rad) of a Cartesian target, or
        every joint within `tolerance` (rad) of a joint-space one."""
        if isinstance(command, JointCommand):
            error = self.env.data.qpos[: len(command.joints)] - command.joints
            return bool(np.max(np.abs(error)) < tolerance)
        turn = rotation_error(command.rotation, self.controller.rotation)
        return bool(
            np.linalg.norm(self.controller.position - command.position) < tolerance
            and np.linalg.norm(turn) < turn_tolerance
        )

    @staticmethod
    def tip_command(tip: np.ndarray, rotation: np.ndarray, fingers: tuple[float, float]) -> Command:
        """Command that puts the fingertips (not the site) at `tip`."""
        return Command(np.asarray(tip) - TIP_OFFSET * rotation[:, 2], rotation, fingers)


def rotation_about_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def heading(vector: np.ndarray) -> float:
    """Azimuth of a vector's horizontal part."""
    return float(np.arctan2(vector[1], vector[0]))

