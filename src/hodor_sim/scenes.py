"""Scene variants of the kitchen: the training scene and out-of-distribution ones.

A policy trained in the default scene (`ind`) is evaluated in scenes that differ only in what its task
does not need, which measures how much it relies on distractors. Every variant leaves the task object
(`KITCHEN_OBJECTS[task]`: its joints, its geoms and what the camera sees of it) exactly as in `ind`,
and the scripted experts still solve the task in it (scripts/experiments/expert_check.py --scene).

  ind                   the default kitchen, as recorded for training.
  kettle-moved          the kettle starts on the back left burner instead of the front left one.
  doors-open            the doors of the other openable objects start open: the microwave (-0.8 rad),
                        the slide cabinet (0.3 m) and the hinge cabinet's left (-1.2 rad) and right
                        (0.5 rad) doors; the right hinge door stays closed in the slide cabinet task,
                        since open it swings in front of the slide cabinet. They stay where they start.
  recolored             every visible geom outside the task object and the robot (counters, walls, floor,
                        oven, hood, other knobs and cabinets, microwave, kettle) takes a colour of a fixed
                        palette, chosen by body; textures stay and are tinted by it.
  distractors-combined  all three of the above.

A scene acts through `apply_scene`, once, when a `KitchenEnv` is built (`KitchenConfig.scene`): object
poses go into the env's initial joint positions, which its reset copies into the simulation (as the
initial-state noise does), and colours into the model's `geom_rgba`, which only rendering reads. The
simulation state is never written after a reset, so stored states re-render and replay as usual.
"""

from __future__ import annotations

import mujoco
import numpy as np

from hodor_schemas import HodorError

from .objects import geom_table

# Scene name -> one-line description (what `--scene` help shows).
SCENES: dict[str, str] = {
    "ind": "the default kitchen, as recorded for training",
    "kettle-moved": "the kettle starts on the back left burner instead of the front left one",
    "doors-open": "the microwave, slide and hinge cabinet doors that are not the task's start open",
    "recolored": "everything but the task object and the robot is recoloured",
    "distractors-combined": "kettle-moved, doors-open and recolored together",
}

# Door joint -> (opening, rad or m; tasks in which it stays closed): its own object's task, and the
# tasks whose object it would hide from the camera. Wider openings of the right hinge door hide part
# of the light switch; the values leave the task objects' masks unchanged (tests/sim/test_scenes.py).
OPEN_DOORS: dict[str, tuple[float, tuple[str, ...]]] = {
    "microwave": (-0.8, ("microwave",)),
    "slide_cabinet": (0.3, ("slide cabinet",)),
    "left_hinge_cabinet": (-1.2, ("hinge cabinet",)),
    "right_hinge_cabinet": (0.5, ("hinge cabinet", "slide cabinet")),
}

# Saturated colours far from the kitchen's greys, blues and whites; none is MuJoCo's default geom
# colour (0.5, 0.5, 0.5), which would hand the colour back to the geom's material.
PALETTE = np.array([
    (0.85, 0.25, 0.20),
    (0.20, 0.65, 0.30),
    (0.95, 0.75, 0.20),
    (0.55, 0.25, 0.80),
    (0.95, 0.45, 0.70),
    (0.20, 0.70, 0.75),
])


def check_scene(name: str) -> str:
    """`name` if it is a scene of `SCENES`, else a one-line HodorError listing them."""
    if name not in SCENES:
        raise HodorError(f"unknown scene {name!r}: choose one of {', '.join(SCENES)}")
    return name


def _move_kettle(model: mujoco.MjModel, task: str, qpos: np.ndarray) -> None:
    # The kettle keeps its place relative to the burner it stands on, so it rests as it does in ind.
    # The camera sees it whole on the back left burner; on the front right one the arm hides most of it.
    shift = model.body("Burner 4").pos - model.body("Burner 2").pos  # same parent, unrotated
    address = model.joint("kettle").qposadr[0]
    qpos[address : address + 2] += shift[:2]


def _open_doors(model: mujoco.MjModel, task: str, qpos: np.ndarray) -> None:
    for joint, (opening, closed_in) in OPEN_DOORS.items():
        if task not in closed_in:
            qpos[model.joint(joint).qposadr[0]] = opening


def _recolor(model: mujoco.MjModel, task: str, qpos: np.ndarray) -> None:
    task_geoms = geom_table(model, [task]).geom_object >= 0
    robot_root = model.body_rootid[model.body("panda0_link0").id]
    robot_geoms = model.body_rootid[model.geom_bodyid] == robot_root
    # Groups 0-2 are the ones drawn by default; collision geoms sit in higher groups.
    for g in np.flatnonzero((model.geom_group <= 2) & ~task_geoms & ~robot_geoms):
        material = model.geom_matid[g]
        # A geom with a material and the default rgba shows the material's colour and alpha; a
        # non-default geom_rgba overrides it. The alpha is kept (the microwave's window stays clear).
        uses_material = material >= 0 and np.array_equal(model.geom_rgba[g], (0.5, 0.5, 0.5, 1.0))
        alpha = model.mat_rgba[material, 3] if uses_material else model.geom_rgba[g, 3]
        model.geom_rgba[g] = (*PALETTE[model.geom_bodyid[g] % len(PALETTE)], alpha)


_CHANGES = {
    "ind": (),
    "kettle-moved": (_move_kettle,),
    "doors-open": (_open_doors,),
    "recolored": (_recolor,),
    "distractors-combined": (_move_kettle, _open_doors, _recolor),
}


def apply_scene(name: str, task: str, model: mujoco.MjModel, init_qpos: np.ndarray) -> np.ndarray:
    """Make `model` show scene `name` for `task`; return the scene's initial joint positions.

    Recolouring edits `model.geom_rgba` in place (call once per model); the returned array is a
    copy of `init_qpos` (the model's full qpos) with the scene's object poses. `ind` changes nothing.
    """
    qpos = np.array(init_qpos, dtype=np.float64)
    for change in _CHANGES[check_scene(name)]:
        change(model, task, qpos)
    return qpos
