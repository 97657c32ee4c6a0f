"""The kitchen's objects and parts, and their masks from MuJoCo's segmentation rendering.

An object is a set of body subtrees of the kitchen model; its parts are its geoms grouped by (body,
material, shape), which separates, for example, the microwave's door, window and handle, or a burner
knob's bar and disk. Masks come from `Renderer.enable_segmentation_rendering()` (a geom id per pixel) of
a stored physics state, so they are exact and the same whether rendered while recording, while
precomputing, or online during evaluation.

`KITCHEN_OBJECTS` is the fixed order of the no-task-conditioning ablation (`--objects all`). Task text is
mapped to objects by name: the built-in entity extractor turns each task of `TASK_TEXT` into exactly the
object's name (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from hodor_schemas import HodorError

from .rendering import CameraConfig, make_renderer, restore_state

# Object name -> bodies whose subtrees make it up, in the fixed order of `--objects all`.
KITCHEN_OBJECTS: dict[str, tuple[str, ...]] = {
    "microwave": ("microwave",),
    "slide cabinet": ("slidecabinet",),
    "hinge cabinet": ("hingecabinet",),
    "light switch": ("lightswitchbaseroot", "lightblock_hinge"),
    "bottom burner": ("knob 2", "Burner 2"),
    "top burner": ("knob 4", "Burner 4"),
    "kettle": ("kettle",),
}

# The task text recorded with each env task.
TASK_TEXT = {
    "microwave": "open the microwave",
    "slide cabinet": "open the slide cabinet",
    "hinge cabinet": "open the hinge cabinet",
    "light switch": "turn on the light switch",
    "bottom burner": "turn on the bottom burner",
}


@dataclass(frozen=True)
class GeomTable:
    """Lookup tables from geom id to object index and global part index (-1: none)."""

    geom_object: np.ndarray  # (ngeom,) int
    geom_part: np.ndarray  # (ngeom,) int
    part_object: np.ndarray  # (num_parts,) int, the object each part belongs to
    part_names: list[str]


def _subtree(model: mujoco.MjModel, root: int) -> list[int]:
    bodies, frontier = [], [root]
    while frontier:
        b = frontier.pop()
        bodies.append(b)
        frontier += [c for c in range(model.nbody) if model.body_parentid[c] == b and c != b]
    return bodies


def geom_table(model: mujoco.MjModel, objects: list[str]) -> GeomTable:
    """Map every visible geom of the named objects to its object and part."""
    unknown = [o for o in objects if o not in KITCHEN_OBJECTS]
    if unknown:
        raise HodorError(f"{unknown[0]!r} is not a kitchen object: the simulator knows {', '.join(KITCHEN_OBJECTS)}")
    geom_object = np.full(model.ngeom, -1, np.int64)
    geom_part = np.full(model.ngeom, -1, np.int64)
    part_object: list[int] = []
    part_names: list[str] = []
    part_ids: dict[tuple, int] = {}
    for k, name in enumerate(objects):
        for root_name in KITCHEN_OBJECTS[name]:
            root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, root_name)
            for body in _subtree(model, root):
                # Groups 0-2 are the ones MuJoCo draws by default; collision geoms sit in group 3.
                for g in np.flatnonzero((model.geom_bodyid == body) & (model.geom_group <= 2)):
                    geom_object[g] = k
                    shape = (
                        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_MESH, model.geom_dataid[g])
                        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH else int(model.geom_type[g])
                    )
                    key = (k, body, int(model.geom_matid[g]), shape)
                    if key not in part_ids:
                        part_ids[key] = len(part_object)
                        part_object.append(k)
                        body_name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body)
                        material = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_MATERIAL, model.geom_matid[g]) or "-"
                        part_names.append(f"{name}/{body_name}/{material}/{shape}")
                    geom_part[g] = part_ids[key]
    return GeomTable(geom_object, geom_part, np.asarray(part_object, np.int64), part_names)


class KitchenMasks:
    """Object and part masks of kitchen states, rendered from one camera."""

    def __init__(self, model: mujoco.MjModel, objects: list[str], camera: CameraConfig, image_size: int):
        self.model = model
        self.data = mujoco.MjData(model)
        self.table = geom_table(model, objects)
        self.renderer = make_renderer(model, image_size)
        self.renderer.enable_segmentation_rendering()
        self.camera = camera.to_mjv()
        self.objects = list(objects)
        self.num_objects = len(objects)

    def render(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Physics state -> object masks (K, H, W) bool and part masks (num_parts, H, W) bool."""
        restore_state(self.model, self.data, state)
        self.renderer.update_scene(self.data, self.camera)
        seg = self.renderer.render()  # (H, W, 2): object id and object type per pixel
        # int(): comparing an array with the pybind enum itself runs a Python comparison per pixel.
        geom = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)  # (H, W)
        obj = np.where(geom >= 0, self.table.geom_object[geom], -1)
        part = np.where(geom >= 0, self.table.geom_part[geom], -1)
        objects = obj[None] == np.arange(self.num_objects)[:, None, None]
        parts = part[None] == np.arange(len(self.table.part_object))[:, None, None]
        return objects, parts

    def close(self) -> None:
        self.renderer.close()


class KitchenFrames:
    """Camera frames of kitchen states, rendered exactly as `KitchenEnv.render` renders them online."""

    def __init__(self, model: mujoco.MjModel, camera: CameraConfig, image_size: int):
        self.model = model
        self.data = mujoco.MjData(model)
        self.renderer = make_renderer(model, image_size)
        self.camera = camera.to_mjv()

    def render(self, state: np.ndarray) -> np.ndarray:
        """Physics state -> (H, W, 3) uint8 RGB."""
        restore_state(self.model, self.data, state)
        self.renderer.update_scene(self.data, self.camera)
        return self.renderer.render().copy()
