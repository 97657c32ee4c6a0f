"""The offline preset's part slots keep what each task's expert acts on, in the random layout.

A part that the cap drops is one the policy never sees: if it is the handle, knob or lever a task needs, the
part level cannot help with that task. The site each scripted expert aims at (experts/tasks.py) lies inside
that handle's geometry, so its pixels, rendered by MuJoCo from the same camera with the geoms hidden, must lie
in one of the object's valid part slots.
"""

import mujoco
import numpy as np
import pytest
import torch

from hodor_pre.precompute_config import resolve_config
from hodor_pre.parts import assign_parts

from hodor_sim.kitchen import TASKS, KitchenConfig, KitchenEnv
from hodor_sim.objects import KITCHEN_OBJECTS, KitchenMasks, geom_table
from hodor_sim.rendering import CameraConfig

# The site each task's expert acts on; the hinge cabinet's task opens the right door.
EXPERT_SITES = {
    "microwave": "microhandle_site",
    "slide cabinet": "slide_site",
    "hinge cabinet": "hinge_site2",
    "light switch": "light_site",
    "bottom burner": "knob2_site",
}
SEEDS = (0, 1, 2, 3, 4)
RULES = resolve_config("offline", {}).parts


def _site_pixels(masks: KitchenMasks, site: str) -> np.ndarray:
    """(H, W) bool: where `site` projects, drawn alone (geoms hidden) in the state `masks` last rendered."""
    option = mujoco.MjvOption()
    option.geomgroup[:] = 0
    option.sitegroup[:] = 1
    masks.renderer.update_scene(masks.data, masks.camera, scene_option=option)
    seg = masks.renderer.render()
    return (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_SITE)) & (seg[..., 0] == masks.model.site(site).id)


def test_every_task_is_one_with_an_expert_site():
    assert set(EXPERT_SITES) == set(TASKS)


def test_every_kitchen_object_fits_the_offline_part_slots():
    # Then the cap never chooses among the simulator's parts, whatever the camera or the state shows.
    with KitchenEnv(task="microwave", render=False) as env:
        counts = {name: len(geom_table(env.model, [name]).part_object) for name in KITCHEN_OBJECTS}
    assert max(counts.values()) <= RULES.max_parts, counts


@pytest.mark.parametrize("task", TASKS)
def test_the_expert_site_is_in_a_valid_part_slot_of_its_object(task):
    site = EXPERT_SITES[task]
    with KitchenEnv(KitchenConfig(task=task, layout="random", render=False)) as env:
        masks = KitchenMasks(env.model, [task], CameraConfig(), 224)
        try:
            missed = []
            for seed in SEEDS:
                env.reset(seed)
                objects, parts = masks.render(env.sim_state())
                pixels = torch.from_numpy(_site_pixels(masks, site))
                assert pixels.any(), f"{site} is out of view on seed {seed}"
                objects = torch.from_numpy(objects)
                slots = assign_parts(objects, objects.flatten(1).any(1), torch.from_numpy(parts), RULES)
                kept = slots.masks[slots.valid & (slots.parent == 0)]  # (n, H, W)
                if not (kept & pixels).flatten(1).sum(1).eq(pixels.sum()).any():
                    missed.append(seed)
        finally:
            masks.close()
    assert not missed, f"{task}: no valid part slot holds {site} on seeds {missed} (max_parts {RULES.max_parts})"
