"""Scene variants: each changes the frame outside the task object and nothing of the task object."""

import functools

import numpy as np
import pytest

from hodor_schemas import HodorError

from hodor_sim import scenes
from hodor_sim.kitchen import OBS_ELEMENT_INDICES, STATE_DIM, TASKS, KitchenConfig, KitchenEnv
from hodor_sim.objects import KitchenMasks

IMAGE = 96
SEED = 3  # a seed with initial-state noise, the same in every scene
# Least share of the frame outside the task object that a variant must change. Measured at 96x96:
# the moved kettle alone changes 2.3%, the open doors 9-20%, the recolouring 67-81%.
MIN_CHANGED = 0.01
VARIANTS = [name for name in scenes.SCENES if name != "ind"]


@functools.cache
def first_frame(task: str, scene: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first frame of episode SEED, the task object's mask in it, and the joint positions."""
    with KitchenEnv(KitchenConfig(task=task, scene=scene, image_size=IMAGE)) as env:
        image = env.reset(SEED)["image"]
        masks = KitchenMasks(env.model, [task], env.config.camera, IMAGE)
        mask = masks.render(env.sim_state())[0][0]
        masks.close()
        return image, mask, env.data.qpos.copy()


@pytest.mark.parametrize("scene", VARIANTS)
@pytest.mark.parametrize("task", TASKS)
def test_variant_leaves_the_task_object_unchanged(task, scene):
    ind_image, ind_mask, ind_qpos = first_frame(task, "ind")
    image, mask, qpos = first_frame(task, scene)
    assert ind_mask.any()
    np.testing.assert_array_equal(mask, ind_mask)
    changed = (image != ind_image).any(axis=-1)
    assert not changed[mask].any(), "pixels of the task object differ"
    assert changed[~mask].mean() > MIN_CHANGED, f"only {changed[~mask].mean():.2%} of the other pixels differ"
    # The robot and the task's joints start where they start in ind.
    same = np.r_[:STATE_DIM, OBS_ELEMENT_INDICES[task]]
    np.testing.assert_array_equal(qpos[same], ind_qpos[same])


def test_unknown_scene_lists_the_valid_ones():
    with pytest.raises(HodorError, match="choose one of ind, kettle-moved"):
        KitchenConfig(task="microwave", scene="kitchen-at-night")


def test_every_scene_is_documented():
    assert all(f"  {name} " in scenes.__doc__ and scenes.SCENES[name] for name in scenes.SCENES)
