"""Rendering and state primitives of the kitchen's MuJoCo model, shared by the env and the mask renderers.

  * `CameraConfig`: the one fixed free camera, stored as plain data so it can go into dataset metadata,
  * `get_state` / `restore_state`: the full physics state (layout `STATE_SPEC`), so that a model can be
    put into a recorded state and re-rendered exactly (frames, segmentation masks); a stored state may
    carry the furniture's offset after it (`hodor_sim.furniture`), which `restore_state` applies first,
  * `make_renderer`: a `Renderer` with the kitchen's slow rendering defaults switched off and its robot
    meshes simplified (`simplify_meshes`), which frees its GL objects in its own context.

`hodor_sim.kitchen` (the env) and `hodor_sim.objects` (object masks and frames of stored states) both
build on these; this module imports neither.
"""

from __future__ import annotations

import atexit
import weakref
from dataclasses import asdict, dataclass

import mujoco
import numpy as np

from hodor_schemas import HodorError

from .furniture import LAYOUT_SIZE, apply_offset, split_state

# The physics state: qpos, qvel and actuator activations; enough to re-render exactly.
STATE_SPEC = mujoco.mjtState.mjSTATE_PHYSICS

MESH_FACE_LIMIT = 4000
"""Visual meshes with more triangles than this are simplified to half of it before rendering (`simplify_meshes`)."""


@dataclass
class CameraConfig:
    """A MuJoCo free camera, stored as plain data so it can go into dataset metadata.

    The default frames the microwave, both upper cabinets, the light switch and the burner
    knobs, closed and open, with the robot, wherever the random layout puts the furniture within
    +-10 cm: every task object stays at least 5 pixels inside a 224x224 frame at the range's
    four corners (tested), so that its box says where it is instead of ending at the frame's
    edge. The env's own view (distance 2.2, elevation -35, look-at (-0.2, 0.5, 2.0)) cuts off
    the cabinets' tops and much of the slide cabinet; this one looks 0.2 m higher, from 0.4 m
    further back, 0.15 m further left and 5 deg less steeply. (Recordings made with the earlier
    default, distance 2.3 and look-at x -0.25, which cut the microwave and the hinge cabinet at
    the left edge for offsets below about -5 cm, keep their camera in their metadata.) At
    224x224 the burner knob covers about 70 pixels and 1 cm of offset moves an object by about
    1 pixel.

    Attributes:
        distance: distance from the look-at point, metres.
        azimuth: rotation about the world z axis, degrees.
        elevation: pitch, degrees (negative looks down).
        lookat: world point the camera looks at, metres.
    """

    distance: float = 2.6
    azimuth: float = 70.0
    elevation: float = -30.0
    lookat: tuple[float, float, float] = (-0.35, 0.5, 2.2)

    def to_mjv(self) -> mujoco.MjvCamera:
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.distance = self.distance
        camera.azimuth = self.azimuth
        camera.elevation = self.elevation
        camera.lookat[:] = self.lookat
        return camera

    def __post_init__(self) -> None:
        self.lookat = tuple(float(v) for v in self.lookat)  # JSON gives a list; equality needs one type

    def as_dict(self) -> dict:
        return {**asdict(self), "lookat": list(self.lookat), "type": "free"}

    @classmethod
    def from_dict(cls, d: dict) -> "CameraConfig":
        """The inverse of `as_dict` (as stored in a recording's metadata)."""
        return cls(**{k: v for k, v in d.items() if k != "type"})


def get_state(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """The physics state of `data` as a float64 vector (layout `STATE_SPEC`)."""
    state = np.empty(mujoco.mj_stateSize(model, STATE_SPEC), dtype=np.float64)
    mujoco.mj_getState(model, data, state, STATE_SPEC)
    return state


def restore_state(model: mujoco.MjModel, data: mujoco.MjData, state: np.ndarray) -> None:
    """Put `model` into a stored state's layout and `data` into its physics state, and recompute kinematics.

    `state` comes from `get_state` (the fixed layout) or `KitchenEnv.sim_state` (with the layout's offset
    appended in the random layout). The layout is written into the model, so every state sets it, also back.
    """
    state = np.asarray(state, dtype=np.float64)
    expected = mujoco.mj_stateSize(model, STATE_SPEC)
    parts = split_state(state, expected)
    if parts is None:
        raise HodorError(
            f"a simulator state has shape {state.shape}, this kitchen model expects ({expected},) or "
            f"({expected + LAYOUT_SIZE},) with a layout: the dataset was recorded with another MuJoCo or "
            "gymnasium-robotics version; re-record it with hodor sim record"
        )
    physics, offset = parts
    apply_offset(model, offset)
    mujoco.mj_setState(model, data, physics, STATE_SPEC)
    mujoco.mj_forward(model, data)


class Renderer(mujoco.Renderer):
    """`mujoco.Renderer` that frees its GL objects in its own context, and before the interpreter exits.

    MuJoCo 3.3's `close` (also run by `__del__`) frees the GL context first and the render context after,
    so the render context is freed in whichever context is current: another renderer's, whose buffers
    it then destroys (its next frames come out garbled). Evaluation keeps several renderers alive (the
    camera's and the segmentation's), so each one frees its own objects here. Renderers still open at
    exit are closed by an atexit hook, while the GL bindings they need still exist.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        _OPEN_RENDERERS.add(self)

    def close(self) -> None:
        if getattr(self, "_mjr_context", None) is not None:
            if self._gl_context:
                self._gl_context.make_current()
            self._mjr_context.free()
            self._mjr_context = None
        if getattr(self, "_gl_context", None):
            self._gl_context.free()
            self._gl_context = None


_OPEN_RENDERERS: weakref.WeakSet[Renderer] = weakref.WeakSet()


@atexit.register
def _close_open_renderers() -> None:
    for renderer in list(_OPEN_RENDERERS):
        renderer.close()


def simplify_meshes(model: mujoco.MjModel, limit: int = MESH_FACE_LIMIT) -> None:
    """Simplify, in `model`, every mesh of more than `limit` triangles that only ever gets drawn, to `limit` / 2.

    The Franka's nine visual meshes hold 134k of the kitchen's 142k triangles, more than a 224 px frame has
    pixels, and a software renderer's cost is in its vertices: drawing the robot takes half of every frame.
    Quadric decimation (fast-simplification) to 2000 triangles a link halves the time of an RGB frame and of
    a segmentation pass; at 224 px about 1 % of the pixels change by more than 10 levels (tests/sim). Every
    renderer of a model goes through here, so frames and masks stay consistent with each other whenever and
    wherever they are rendered. Only meshes whose geoms never collide are touched, and the simulation reads
    no visual mesh, so physics is unchanged; a mesh already at most `limit` is left as it is, so calling this
    again changes nothing. Vertex normals are the area-weighted normals of the simplified faces.
    """
    import fast_simplification

    mesh_geoms = model.geom_type == mujoco.mjtGeom.mjGEOM_MESH
    for mesh in np.flatnonzero(model.mesh_facenum > limit):
        geoms = mesh_geoms & (model.geom_dataid == mesh)
        if model.geom_contype[geoms].any() or model.geom_conaffinity[geoms].any() or model.mesh_texcoordadr[mesh] >= 0:
            continue
        v0, nv = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        f0, nf = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
        points, faces = fast_simplification.simplify(
            model.mesh_vert[v0 : v0 + nv].astype(np.float64), model.mesh_face[f0 : f0 + nf].astype(np.int64), target_count=limit // 2
        )  # (V', 3), (F', 3) indices into points
        if len(points) > model.mesh_normalnum[mesh]:
            continue  # no room for a normal per vertex in the mesh's own range
        corners = points[faces]  # (F', 3, 3)
        face_normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])  # (F', 3), length ~ area
        normal = np.zeros_like(points)
        np.add.at(normal, faces.ravel(), np.repeat(face_normal, 3, axis=0))
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        # The simplified mesh takes the first slots of the mesh's own ranges; the counts shrink to it.
        n0 = model.mesh_normaladr[mesh]
        model.mesh_vert[v0 : v0 + len(points)] = points
        model.mesh_normal[n0 : n0 + len(points)] = normal
        model.mesh_face[f0 : f0 + len(faces)] = faces
        model.mesh_facenormal[f0 : f0 + len(faces)] = faces
        model.mesh_vertnum[mesh] = model.mesh_normalnum[mesh] = len(points)
        model.mesh_facenum[mesh] = len(faces)


def make_renderer(model: mujoco.MjModel, image_size: int) -> mujoco.Renderer:
    """A `mujoco.Renderer` with the kitchen's slow defaults switched off and its robot simplified.

    The kitchen asks for 4096^2 shadow maps, 8x multisampling and a 2560x1920 offscreen
    buffer, which renders at 1-2 fps on a CPU. Shadows, multisampling and reflections off and a
    buffer of the render size bring it to about 30 fps at 224x224; simplified robot meshes
    (`simplify_meshes`) to about 60. This edits `model`'s visual settings and visual meshes,
    which only rendering reads.
    """
    simplify_meshes(model)
    model.light_castshadow[:] = 0
    model.vis.quality.shadowsize = 0
    model.vis.quality.offsamples = 0
    model.vis.global_.offwidth = image_size
    model.vis.global_.offheight = image_size
    renderer = Renderer(model, image_size, image_size)
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    return renderer
