"""One scripted expert per kitchen task.

Targets come from the simulator each step (site positions, door frames and angles), so the
scripts follow the arm's and the objects' actual state under initial-state and action noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium_robotics.envs.franka_kitchen.kitchen_env import OBS_ELEMENT_GOALS

from hodor_sim.experts.base import (
    FINGER_CLOSED,
    Command,
    Phase,
    ScriptedExpert,
    heading,
    rotation_about_z,
)
from hodor_sim.experts.controller import ControllerConfig, gripper_rotation, rotation_error

FORWARD = np.pi / 2  # yaw of a gripper pointing at the kitchen (world +y)


@dataclass(frozen=True)
class SwingDoorSpec:
    """How to hook a hinged door's handle bar and swing the door open.

    Points are fingertip positions in the door body's frame (origin on the hinge axis,
    z up); the approach direction is given in that frame too, so the hand turns with the door.

    Attributes:
        door_body: the door's body, whose origin lies on the hinge.
        door_joint: the hinge joint.
        goal: hinge angle the pull drives the door to.
        front: fingertip point away from the handle, reached first.
        entry: fingertip point beside the handle, from where the fingers slide in.
        hook: fingertip point around or behind the handle bar, where the pull starts.
        approach_yaw: azimuth of the approach axis in the door frame (rad).
        pitch: elevation of the approach axis (rad).
        roll: turn of the hand about its approach axis (rad).
        entry_fingers: finger openings while reaching the hook point (m).
        entry_tolerance: distance (m) from the entry point at which the slide towards the hook starts.
        hook_tolerance: distance (m) from the hook point at which the grip (or the pull) starts. A phase that
            misses its tolerance ends on its step limit instead, a count the policy cannot see, so these sit above
            the distances at which the hand comes to rest against the handle.
        pull_fingers: finger openings while pulling (m).
        grip_steps: steps spent closing the fingers to pull_fingers before pulling.
        lead: how far ahead of the door's angle the pull target runs (rad).
        lost_distance: distance (m) between the hand and the hook point at the door's
            current angle beyond which the handle counts as lost and is hooked again;
            above the distances seen while pulling (the fingers' contact sits off the
            hook point by up to 3 cm for the microwave, 5 cm for the hinge cabinet).
    """

    door_body: str
    door_joint: str
    goal: float
    front: tuple[float, float, float]
    entry: tuple[float, float, float]
    hook: tuple[float, float, float]
    approach_yaw: float
    pitch: float
    roll: float
    entry_fingers: tuple[float, float]
    entry_tolerance: float
    hook_tolerance: float
    pull_fingers: tuple[float, float]
    grip_steps: int
    lead: float
    lost_distance: float


class SwingDoorExpert(ScriptedExpert):
    """Hooks the fingers around a door's handle bar and pulls it along the door's arc.

    Pulling a handle along the approach axis holds only by friction and slips at a few
    newtons, about the door's own friction. Here the approach axis runs along the door, so
    the pull presses the side of a finger against the bar. The hook target moves with the
    door, so the door starts opening as soon as the fingers press on the bar.
    """

    spec: SwingDoorSpec

    def _phases(self) -> list[Phase]:
        spec = self.spec
        return [
            # The hand must be turned before it closes in on the handle: turning near the
            # door swings the wrist into the neighbouring cabinet.
            Phase("front", lambda: self._at(spec.front, spec.entry_fingers),
                  lambda c: self.reached(c, 0.03, 0.15), 40),
            Phase("entry", lambda: self._at(spec.entry, spec.entry_fingers),
                  lambda c: self.reached(c, spec.entry_tolerance), 25),
            Phase("hook", lambda: self._at(spec.hook, spec.entry_fingers),
                  lambda c: self.reached(c, spec.hook_tolerance), 25),
            # No grip where the fingers pull as they entered: a phase of no steps would show as left on its timer.
            *([Phase("grip", lambda: self._at(spec.hook, spec.pull_fingers), max_steps=spec.grip_steps)]
              if spec.grip_steps else []),
            Phase("pull", self._pull, retry=self._lost, retry_from="entry"),
        ]

    def _lost(self) -> bool:
        # While the fingers press on the bar the hand stays at the hook point of the door's
        # current pose; once the bar slips out the hand runs on towards the pull target.
        hook = self._at(self.spec.hook, self.spec.pull_fingers).position
        return bool(np.linalg.norm(self.controller.position - hook) > self.spec.lost_distance)

    def _at(self, point, fingers, turn: float = 0.0) -> Command:
        """Fingertips at a door-frame point carried `turn` rad further about the hinge.

        The hand keeps the orientation it has in the door's current frame: turning it
        ahead with the target as well swings the fingers into the door and off the bar.
        """
        spec = self.spec
        hinge, frame = self.body_frame(spec.door_body)
        approach = frame @ np.array([np.cos(spec.approach_yaw), np.sin(spec.approach_yaw), 0.0])
        rotation = gripper_rotation(heading(approach), spec.pitch, spec.roll)
        tip = hinge + rotation_about_z(turn) @ frame @ np.asarray(point)
        return self.tip_command(tip, rotation, fingers)

    def _pull(self) -> Command:
        # The target runs `lead` ahead of the door along its arc, never past the goal, so
        # the fingers keep pressing on the bar and the door comes to rest at the goal.
        spec = self.spec
        angle = self.joint(spec.door_joint)
        step = np.sign(spec.goal) * spec.lead
        target = min(angle + step, spec.goal) if step > 0 else max(angle + step, spec.goal)
        return self._at(spec.hook, spec.pull_fingers, target - angle)


class HingeCabinetExpert(SwingDoorExpert):
    """Opens the right door of the hinge cabinet (hinge_site2) to its goal of 1.45 rad.

    The closed fingers enter the 6 cm gap between the handle bar and the door from the
    hinge side, pointing 20 deg into the door so the hand stays clear of it, rolled so their
    thin side faces the door, and pitched up 20 deg, which brings the wrist closer to the
    shoulder: level, the arm runs out of reach before the door moves. `ready` is the
    inverse-kinematics solution of the front pose; the posture keeps the arm on the branch
    on which the elbow and joint 7 stay clear of their limits over the whole swing.
    """

    task = "hinge cabinet"
    ready = (0.4, -0.31, 0.18, -1.86, 2.15, 0.85, -0.41)
    posture = (0.1, 0.9, 1.5, -0.9, 0.3, 1.5, 0.2)
    spec = SwingDoorSpec(
        door_body="hingerightdoor",
        door_joint="right_hinge_cabinet",
        goal=float(OBS_ELEMENT_GOALS["hinge cabinet"][1]),
        # The bar is at (-0.302, -0.128), 4.4 cm thick, 6.1 cm in front of the door face.
        front=(-0.20, -0.25, 0.0),
        entry=(-0.20, -0.075, 0.0),
        hook=(-0.33, -0.075, 0.0),
        approach_yaw=np.pi - np.radians(20),
        pitch=np.radians(20),
        roll=np.pi / 2,
        entry_fingers=FINGER_CLOSED,
        # The closed fingers come to rest against the bar 1-3 cm short of the hook point, so 13 and 27 of 40 recorded
        # episodes at +-10 cm leave entry and hook on their step limits. At 2.5 cm 0 and 7 do, but the oracle trained
        # on those demonstrations did no better (docs/results.md, the regime), so the tolerances stay.
        entry_tolerance=0.015,
        hook_tolerance=0.01,
        pull_fingers=FINGER_CLOSED,
        grip_steps=0,
        lead=0.15,
        lost_distance=0.07,
    )


class MicrowaveExpert(SwingDoorExpert):
    """Opens the microwave door (goal -0.75 rad, success below about -0.45).

    The gap behind the microwave's handle (3.8 cm) is too thin for the closed fingers, so
    the open fingers straddle the bar and close on it. The kettle stands 19 cm right of
    the handle and the control panel's front plate 4.5 cm beside it, so the hand comes from
    above and in front: 60 deg off the door towards the robot, pitched 45 deg down, which
    keeps the wrist above the kettle and the wide hand off the plate. `ready` and `posture`
    are inverse-kinematics solutions of the front and hook poses on a branch that stays
    clear of the kettle and of joint limits over the whole swing.
    """

    task = "microwave"
    ready = (0.54, 0.29, 0.3, -2.09, -1.78, 1.51, -1.42)
    posture = (0.87, 0.97, -0.08, -1.39, -1.48, 1.61, -1.62)
    spec = SwingDoorSpec(
        door_body="microdoorroot",
        door_joint="microwave",
        goal=float(OBS_ELEMENT_GOALS["microwave"][0]),
        # The bar is at (0.475, -0.108), 4 cm thick; entry and front lie 12 and 22 cm back
        # along the approach axis from the hook point.
        front=(0.538, -0.235, 0.216),
        entry=(0.502, -0.173, 0.145),
        hook=(0.46, -0.10, 0.06),
        approach_yaw=np.pi - np.radians(60),
        pitch=np.radians(-45),
        roll=-np.pi,
        entry_fingers=(0.032, 0.032),
        entry_tolerance=0.015,
        hook_tolerance=0.01,
        pull_fingers=FINGER_CLOSED,
        grip_steps=5,
        lead=0.15,
        lost_distance=0.045,
    )


class SlideCabinetExpert(ScriptedExpert):
    """Pushes the slide cabinet's handle bar in +x from its left side, to the goal opening."""

    task = "slide cabinet"
    goal = float(OBS_ELEMENT_GOALS["slide cabinet"][0])
    # Closed fingers, pointing at the cabinet: their 5 cm wide pair pushes with its side.
    rotation = gripper_rotation(FORWARD)
    # Fingertips left of the bar, below its middle, reaching 3 cm past its axis into the 5 cm
    # gap behind it, so the fingers' side (not their rounded tips) meets the bar.
    beside = np.array([-0.055, 0.03, -0.05])

    def _phases(self) -> list[Phase]:
        return [
            Phase("front", lambda: self._tip(self.beside + [0.0, -0.10, 0.0]),
                  lambda c: self.reached(c, 0.02), 40),
            Phase("beside", lambda: self._tip(self.beside), lambda c: self.reached(c, 0.01), 20),
            Phase("push", lambda: self._tip(self.beside + [self.goal, 0.0, 0.0])),
        ]

    def _tip(self, offset: np.ndarray) -> Command:
        # Offsets are taken from the bar's closed position, so the push ends at the goal.
        bar = self.site("slide_site") - [self.joint("slide_cabinet"), 0.0, 0.0]
        return self.tip_command(bar + offset, self.rotation, FINGER_CLOSED)


class LightSwitchExpert(ScriptedExpert):
    """Sweeps the light switch's lever tip in -x with the side of the closed fingers."""

    task = "light switch"
    rotation = gripper_rotation(FORWARD)
    sweep = 0.12  # m in -x; the lever tip travels about 5.5 cm to the goal
    # Site (not fingertip) offset from the lever tip: the pads, 3-5 cm around the site, rest
    # on the lever tip's +x side. Higher, the fingers ride over the rounded lever; level, they
    # brush the bottom burner's knob just right of and below it (turning it under 0.1 rad).
    beside = np.array([0.05, -0.01, 0.0])

    def _phases(self) -> list[Phase]:
        return [
            Phase("front", lambda: self._site_at(self.beside + [0.03, -0.11, 0.0]),
                  lambda c: self.reached(c, 0.02), 40),
            Phase("beside", lambda: self._site_at(self.beside),
                  lambda c: self.reached(c, 0.01), 20),
            Phase("sweep", lambda: self._site_at(self.beside - [self.sweep, 0.0, 0.0])),
        ]

    def _site_at(self, offset) -> Command:
        # Offsets are taken from the lever tip's rest position (the switch turned back to
        # 0 about its vertical hinge), so the script does not drift as the lever moves.
        hinge = self.env.data.body("lightswitchroot").xpos
        tip = rotation_about_z(-self.joint("light_switch")) @ (self.site("light_site") - hinge)
        return Command(hinge + tip + offset, self.rotation, FINGER_CLOSED)


class BottomBurnerExpert(ScriptedExpert):
    """Grasps the bottom burner's knob (knob 2) and turns it by rolling the hand.

    The knob's axis is world -y and the approach axis world +y, so rolling the hand turns
    the knob, through joint 7 alone in the posture used here. Cartesian moves from the start
    pose reach the knob on a branch that ends at joint 6's limit, short of the knob, so the
    arm first moves in joint space to `ready`, the inverse-kinematics solution for the
    pre-grasp pose (collision-free along the straight joint-space path). The hand is rolled
    by -pi there (the same grasp as roll 0 for the symmetric fingers), which leaves joint 7
    room for the turn. The knob's bar is 2.8 cm wide; closer than 3 cm from the knob's site
    the fingertips hit its disk.
    """

    task = "bottom burner"
    ready = (0.17, -0.23, 0.39, -2.41, -2.3, 0.8, -0.58)
    posture = ready
    # No integral term: its accumulated error is state a policy cannot see, and on this task the labels it shapes
    # are what held the oracle back (0.50 / 0.40 with it, 0.95 / 0.90 without, at 100 demonstrations; the failed
    # rollouts reached the knob 2-8 cm too high or low; docs/results.md, the regime). The script still succeeds
    # from every start, in 53 steps on the fixed layout against 70. The other tasks keep it: the hinge cabinet's
    # oracle does not gain from its removal (0.80 / 0.75 against 0.70 / 0.95), and its expert slows by a third.
    controller_config = ControllerConfig(integral_gain=0.0)
    grasp_roll = -np.pi
    turn = 1.0  # rad of the hand's roll past the grasp; the knob lags the hand and must pass about -0.58
    turn_rate = 0.1  # rad per step: the roll target's ramp over the turn's steps, where `turn_lead` is None
    turn_lead: float | None = None
    """How far (rad) the roll target runs ahead of the hand's own roll, up to `turn`; None: the target ramps at
    `turn_rate` over the phase's steps instead, a count the policy cannot see."""
    fingers_open = (0.03, 0.03)

    def _phases(self) -> list[Phase]:
        return [
            Phase("front", lambda: self._site_at(-0.12, self.fingers_open),
                  lambda c: self.reached(c, 0.02), 20),
            Phase("in", lambda: self._site_at(-0.03, self.fingers_open),
                  lambda c: self.reached(c, 0.008), 20),
            Phase("grip", lambda: self._site_at(-0.03, FINGER_CLOSED), max_steps=5),
            Phase("turn", lambda: self._site_at(-0.03, FINGER_CLOSED, self._turn_target())),
        ]

    def _turn_target(self) -> float:
        if self.turn_lead is None:
            return self.ramp(self.turn, self.turn_rate)
        return min(self.roll() + self.turn_lead, self.turn)

    def roll(self) -> float:
        """The hand's roll past the grasp's (rad), about the approach axis (world +y)."""
        grasp = gripper_rotation(FORWARD, 0.0, self.grasp_roll)
        return float(rotation_error(self.controller.rotation, grasp)[1])

    def _site_at(self, dy: float, fingers, turn: float = 0.0) -> Command:
        knob = self.site("knob2_site")  # on the knob's axis, so it stays put as the knob turns
        rotation = gripper_rotation(FORWARD, 0.0, self.grasp_roll + turn)
        return Command(knob + [0.0, dy, 0.0], rotation, fingers)


EXPERTS: dict[str, type[ScriptedExpert]] = {
    cls.task: cls
    for cls in (
        MicrowaveExpert,
        SlideCabinetExpert,
        HingeCabinetExpert,
        LightSwitchExpert,
        BottomBurnerExpert,
    )
}
