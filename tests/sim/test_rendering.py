"""Rendering primitives: the simplified robot meshes (rendering.simplify_meshes)."""

import mujoco
import numpy as np

from hodor_sim import rendering
from hodor_sim.kitchen import KitchenEnv
from hodor_sim.rendering import MESH_FACE_LIMIT, simplify_meshes


def fresh_model() -> mujoco.MjModel:
    return KitchenEnv(task="microwave", render=False).model


def frame(model: mujoco.MjModel, seed: int = 3, size: int = 224) -> np.ndarray:
    env = KitchenEnv(task="microwave", render=False)
    env.reset(seed=seed)
    renderer = rendering.make_renderer(model, size)
    data = mujoco.MjData(model)
    rendering.restore_state(model, data, env.sim_state())
    renderer.update_scene(data, env.config.camera.to_mjv())
    image = renderer.render().copy()
    renderer.close()
    env.close()
    return image


def test_only_the_large_visual_meshes_change_and_again_nothing():
    model = fresh_model()
    before = model.mesh_facenum.copy()
    simplify_meshes(model)
    changed = np.flatnonzero(model.mesh_facenum != before)
    names = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_MESH, int(i)) for i in changed}
    # The Franka's nine visual meshes, nothing the simulation collides with.
    assert names == {f"link{i}_viz" for i in range(8)} | {"hand_viz"}
    assert (model.mesh_facenum[changed] <= MESH_FACE_LIMIT).all() and (before[changed] > MESH_FACE_LIMIT).all()
    assert model.mesh_facenum.sum() < 0.25 * before.sum()
    after = (model.mesh_facenum.copy(), model.mesh_vert.copy(), model.mesh_face.copy())
    simplify_meshes(model)
    for a, b in zip(after, (model.mesh_facenum, model.mesh_vert, model.mesh_face)):
        np.testing.assert_array_equal(a, b)


def test_simplified_frame_looks_like_the_full_one(monkeypatch):
    simplified = frame(fresh_model())
    monkeypatch.setattr(rendering, "simplify_meshes", lambda model: None)
    full = frame(fresh_model())
    diff = np.abs(simplified.astype(int) - full.astype(int)).max(-1)  # (H, W)
    assert diff.any(), "the robot's meshes were not simplified"
    assert (diff > 10).mean() < 0.03  # measured: about 1 % of the pixels
