"""The Cartesian controller all scripted experts share."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from hodor_sim.kitchen import ACTION_HIGH, ACTION_LOW, ARM_DOF, EE_SITE, KitchenEnv


def gripper_rotation(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Canonical gripper orientation as the end-effector site's 3x3 rotation (columns = axes).

    The site's z axis is the approach axis (wrist to fingertips) and its y axis the direction
    the fingers close along. The approach axis points at azimuth `yaw` (from world +x) and
    elevation `pitch`; at roll 0 the fingers close horizontally, and `roll` turns the hand
    about its approach axis (pi/2: fingers close in the vertical plane of the approach axis).
    """
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    approach = np.array([cp * cy, cp * sy, sp])
    closing = np.array([sy, -cy, 0.0])
    canonical = np.column_stack([np.cross(closing, approach), closing, approach])
    c, s = np.cos(roll), np.sin(roll)
    about_approach = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return canonical @ about_approach


def rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Rotation vector (world frame) that turns `current` into `target`."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, (target @ current.T).ravel())
    error = np.empty(3)
    mujoco.mju_quat2Vel(error, quat, 1.0)
    return error


@dataclass
class ControllerConfig:
    """Gains of the Cartesian controller; distances in metres, angles in radians.

    Attributes:
        position_gain: fraction of the position error commanded per step.
        rotation_gain: fraction of the orientation error commanded per step.
        max_step: largest commanded end-effector displacement per step.
        max_rotation_step: largest commanded rotation per step.
        integral_gain: weight of the accumulated position error.
        integral_limit: bound on the accumulated error (per axis).
        damping: damped-least-squares regulariser.
        limit_margin: joints are kept this far inside their limits.
        finger_gain: finger action per metre of finger-opening error.
        posture_gain: fraction of the posture error corrected per step, in the null space. At 0.1
            the hinge cabinet and microwave arms slid onto another branch and stalled when the
            random layout brings the furniture 6-10 cm closer; 0.3 keeps them on theirs.
        joint_gain: fraction of the joint error commanded per step in joint-space moves.
        max_joint_step: largest commanded joint displacement per step in joint-space moves.
    """

    position_gain: float = 0.6
    rotation_gain: float = 0.5
    max_step: float = 0.03
    max_rotation_step: float = 0.15
    integral_gain: float = 0.3
    integral_limit: float = 0.1
    damping: float = 0.05
    limit_margin: float = 0.02
    finger_gain: float = 6.0
    posture_gain: float = 0.3
    joint_gain: float = 0.5
    max_joint_step: float = 0.15


class CartesianController:
    """Drives the end-effector site to a pose through the env's joint-velocity action.

    The env turns an action a into a position-servo target q + 2 a dt around the current
    joint positions, so a zero action leaves the arm to sag under gravity. The arm's output
    therefore has three parts, all servo offsets (rad) divided by 2 dt:
      * a resolved-rate term: damped least squares of the site Jacobian over the 7 arm joints
        maps the wanted displacement and rotation to joint displacements, keeping joints
        inside their limits (see `_solve`) and, given a posture, pulling the redundant
        degree of freedom towards it in the task's null space;
      * gravity feed-forward: the offset whose servo force kp * offset cancels qfrc_bias;
      * an integral term on the position error, for what the feed-forward misses (contact
        forces, the servo's lag); without it the arm stops a few centimetres short.
    Each finger is driven to its own opening: fully open fingers jam on nearby geometry.
    `joint_action` moves the arm to joint angles instead, with the same feed-forward.
    """

    def __init__(self, env: KitchenEnv, config: ControllerConfig | None = None) -> None:
        self.env = env
        self.config = config or ControllerConfig()
        model = env.model
        self.site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, EE_SITE)
        # The env clips servo targets to its own bounds (joint 4 <= 0, joint 6 >= 0) on top of
        # the model's joint ranges: a joint is limited by whichever is tighter.
        bounds = env.joint_bounds[:ARM_DOF]
        ranges = model.jnt_range[:ARM_DOF]
        self.q_low = np.maximum(bounds[:, 0], ranges[:, 0])
        self.q_high = np.minimum(bounds[:, 1], ranges[:, 1])
        self.kp = model.actuator_gainprm[:ARM_DOF, 0].copy()
        # Servo offset of an action of 1: the env's velocity scale (2) times the step length.
        self.offset_per_action = 2.0 * env.dt
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self.integral = np.zeros(3)

    def reset(self) -> None:
        self.integral[:] = 0.0

    @property
    def position(self) -> np.ndarray:
        return self.env.data.site_xpos[self.site_id].copy()

    @property
    def rotation(self) -> np.ndarray:
        return self.env.data.site_xmat[self.site_id].reshape(3, 3).copy()

    def action(
        self,
        target_position: np.ndarray,
        target_rotation: np.ndarray,
        finger_widths: tuple[float, float],
        posture: np.ndarray | None = None,
    ) -> np.ndarray:
        cfg = self.config
        error = np.asarray(target_position) - self.position
        self.integral = np.clip(self.integral + error, -cfg.integral_limit, cfg.integral_limit)
        linear = _clip_norm(cfg.position_gain * error, cfg.max_step)
        linear = linear + cfg.integral_gain * self.integral
        angular = _clip_norm(
            cfg.rotation_gain * rotation_error(target_rotation, self.rotation),
            cfg.max_rotation_step,
        )
        dq = self._solve(np.concatenate([linear, angular]), posture)
        return self._to_action(dq, finger_widths)

    def joint_action(self, joints: np.ndarray, finger_widths: tuple[float, float]) -> np.ndarray:
        """Action moving the arm straight to joint angles `joints` (a joint-space waypoint)."""
        cfg = self.config
        dq = np.clip(cfg.joint_gain * (np.asarray(joints) - self.env.data.qpos[:ARM_DOF]),
                     -cfg.max_joint_step, cfg.max_joint_step)
        return self._to_action(dq, finger_widths)

    def gravity_offset(self) -> np.ndarray:
        """(7,) the servo offset (rad) whose force kp * offset cancels gravity at the current state."""
        return self.env.data.qfrc_bias[:ARM_DOF] / self.kp

    def _to_action(self, dq: np.ndarray, finger_widths: tuple[float, float]) -> np.ndarray:
        data = self.env.data
        arm = (dq + self.gravity_offset()) / self.offset_per_action
        q_fingers = data.qpos[ARM_DOF : ARM_DOF + 2]
        fingers = self.config.finger_gain * (np.asarray(finger_widths) - q_fingers)
        action = np.concatenate([arm, fingers])
        return np.clip(action, ACTION_LOW, ACTION_HIGH).astype(np.float32)

    def _solve(self, twist: np.ndarray, posture: np.ndarray | None) -> np.ndarray:
        """Damped least squares for the arm joints, respecting the joint limits.

        A joint that the solution would drive past a limit moves only up to it (not at all
        if it is there already: joint 2 starts at its lower limit); its share of the motion
        is taken out of the twist and the other joints are re-solved for the rest. Pretending
        a blocked joint can move bends the whole motion.
        """
        mujoco.mj_jacSite(self.env.model, self.env.data, self._jacp, self._jacr, self.site_id)
        jac = np.vstack([self._jacp[:, :ARM_DOF], self._jacr[:, :ARM_DOF]])
        q = self.env.data.qpos[:ARM_DOF]
        low = self.q_low + self.config.limit_margin
        high = self.q_high - self.config.limit_margin
        free = np.ones(ARM_DOF, dtype=bool)
        clamped = np.zeros(ARM_DOF)
        for _ in range(ARM_DOF):
            j = jac * free
            pinv = j.T @ np.linalg.inv(j @ j.T + self.config.damping**2 * np.eye(6))
            dq = pinv @ (twist - jac @ clamped)
            if posture is not None:
                # The posture only acts in the null space of the task.
                pull = self.config.posture_gain * (posture - q) * free
                dq += (np.eye(ARM_DOF) - pinv @ j) @ pull
            dq = np.where(free, dq, clamped)
            over = free & (((q + dq < low) & (dq < 0)) | ((q + dq > high) & (dq > 0)))
            if not over.any():
                break
            room_down, room_up = np.minimum(low - q, 0.0), np.maximum(high - q, 0.0)
            clamped[over] = np.clip(dq, room_down, room_up)[over]
            free &= ~over
        return dq


def _clip_norm(vector: np.ndarray, limit: float) -> np.ndarray:
    norm = np.linalg.norm(vector)
    return vector if norm <= limit else vector * (limit / norm)
