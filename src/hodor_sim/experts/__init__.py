"""Scripted experts for the five kitchen tasks, sharing one Cartesian controller.

Experts read privileged simulator state (site positions, joint angles, door frames) from
the env's MjModel/MjData and act only through the 9-D joint-velocity action they return.
"""

from __future__ import annotations

from hodor_schemas import HodorError
from hodor_sim.experts.base import Command, Phase, ScriptedExpert
from hodor_sim.experts.controller import CartesianController, ControllerConfig, gripper_rotation
from hodor_sim.experts.tasks import EXPERTS
from hodor_sim.kitchen import KitchenEnv

Expert = ScriptedExpert


def make_expert(task: str, env: KitchenEnv, controller: ControllerConfig | None = None) -> Expert:
    """The scripted expert for `task`, acting on `env` (which may score another task, as in a chain)."""
    if task not in EXPERTS:
        raise HodorError(f"no scripted expert for task {task!r}: choose one of {', '.join(EXPERTS)}")
    return EXPERTS[task](env, controller)


__all__ = [
    "CartesianController",
    "Command",
    "ControllerConfig",
    "EXPERTS",
    "Expert",
    "Phase",
    "ScriptedExpert",
    "gripper_rotation",
    "make_expert",
]
