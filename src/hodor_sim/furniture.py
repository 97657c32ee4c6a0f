"""Kitchen layouts: where the furniture stands relative to the robot in an episode.

In the `fixed` layout every object stands where the FrankaKitchen-v1 model puts it, in every episode, so a
policy that sees only the robot's joints can remember where each handle is. In the `random` layout each
episode's seed moves the kitchen, the `desk` body and everything under it (counters, oven and knobs, back
wall, cabinets, microwave, light switch) together with the kettle standing on it, as one rigid block in the
counter plane, by an offset drawn uniformly from [-range, range]^2 metres; the robot stays. Where a handle
is can then only be seen. There is no rotation: the slide cabinet, light switch and burner experts push
and turn along the kitchen's axes, which then stay the world's.

The offset is part of the stored state (`hodor_sim.rendering.restore_state`): a layout state is the
physics state followed by the offset (`LAYOUT_SIZE` values, metres), a state of the physics alone is the
fixed layout, which keeps recordings made before layouts existed readable and leaves fixed-layout
recordings exactly as they were. The offset is written into the model (`body_pos` of the desk), which
only kinematics and rendering read; the kettle, a free body, is moved through its initial joint positions.
"""

from __future__ import annotations

import mujoco
import numpy as np

from hodor_schemas import HodorError

LAYOUTS = ("fixed", "random")

DEFAULT_RANGE = 0.08
"""Half-width (m) of the offset's range in the random layout. The scripted experts solved all 30 episodes of
every task at 0.04, 0.08 and 0.10 without action noise; at 0.15 the microwave, hinge cabinet and light switch
fail in 17-27% (the furniture leaves the arm's reach or comes too close): scripts/experiments/expert_check.py --layout
random --range 0.04 0.08 0.1 0.15. 0.08 keeps a margin below where they start to fail."""

LAYOUT_SIZE = 2
"""Values a layout adds to the physics state: the offset in x and y (m)."""

FURNITURE = "desk"
"""The body whose subtree is the kitchen furniture."""
FIXED_FURNITURE_POS = (-0.1, 0.75, 0.0)
"""Where the kitchen model puts `FURNITURE` (its parent is the world): the fixed layout."""
LOOSE_BODIES = ("kettle",)
"""Free bodies standing on the furniture, moved with it."""


def check_layout(name: str) -> str:
    """`name` if it is a layout of `LAYOUTS`, else a one-line HodorError listing them."""
    if name not in LAYOUTS:
        raise HodorError(f"unknown layout {name!r}: choose one of {', '.join(LAYOUTS)}")
    return name


def sample_offset(rng: np.random.Generator, layout_range: float) -> np.ndarray:
    """An episode's furniture offset (x, y), uniform in [-layout_range, layout_range]^2 metres."""
    return rng.uniform(-layout_range, layout_range, LAYOUT_SIZE)


def apply_offset(model: mujoco.MjModel, offset: np.ndarray) -> None:
    """Put the furniture of `model` at `offset` (m) from its fixed place; a zero offset restores the fixed layout."""
    pos = np.array(FIXED_FURNITURE_POS)
    pos[:LAYOUT_SIZE] += offset
    model.body(FURNITURE).pos[:] = pos


def move_loose_bodies(model: mujoco.MjModel, qpos: np.ndarray, offset: np.ndarray) -> None:
    """Shift the free bodies standing on the furniture by `offset` in `qpos` (a full joint position vector)."""
    for name in LOOSE_BODIES:
        address = model.joint(name).qposadr[0]
        qpos[address : address + LAYOUT_SIZE] += offset


def with_offset(physics: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The stored state of a layout: the physics state followed by the offset."""
    return np.concatenate([physics, np.asarray(offset, dtype=np.float64)])


def split_state(state: np.ndarray, physics_size: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(physics state, offset) of a stored state; a physics state alone has offset zero (the fixed layout).

    None if the size fits neither form (a state of another model)."""
    if state.shape == (physics_size,):
        return state, np.zeros(LAYOUT_SIZE)
    if state.shape == (physics_size + LAYOUT_SIZE,):
        return state[:physics_size], state[physics_size:]
    return None
