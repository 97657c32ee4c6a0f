"""The slot-layout table: what the cache, SlotTree and the policy's levels are derived from."""

from dataclasses import fields

import numpy as np

from hodor_schemas import CacheSpec, CameraSpec, SlotTree, camera_array_shapes
from hodor_schemas.slots import LEVEL_FIELDS, LEVELS, SLOT_ARRAYS, SLOT_FIELDS, array_path, field_path, level_arrays


def test_every_slot_tree_field_has_one_array():
    assert sorted(f.name for f in fields(SlotTree)) == sorted(a.field for a in SLOT_ARRAYS)
    assert len({a.path for a in SLOT_ARRAYS}) == len(SLOT_ARRAYS)
    assert [a.level for a in SLOT_ARRAYS] == sorted((a.level for a in SLOT_ARRAYS), key=LEVELS.index)


def test_level_fields_leave_out_masks():
    assert LEVEL_FIELDS == {
        "scene": ("scene_feature", "scene_box"),
        "objects": ("object_feature", "object_box", "object_valid"),
        "parts": ("part_feature", "part_box", "part_valid", "part_parent"),
        "dense": ("dense_feature",),
    }
    assert [a.name for a in level_arrays("parts")] == ["feature", "box", "valid", "parent", "mask"]


def test_paths_fill_and_shapes():
    assert array_path("observation.images.top", "objects", "valid") == "cameras/observation.images.top/objects/valid"
    assert field_path("wrist", "part_parent") == "cameras/wrist/parts/parent"
    assert SLOT_FIELDS["part_parent"].fill_value == -1 and SLOT_FIELDS["object_valid"].fill_value is False
    spec = CacheSpec(episodes=(0, 1), lengths=(3, 2), entities=("a", "b"), max_parts=3, action_dim=2, state_dim=0,
                     cameras=(CameraSpec("top", scene_dim=5, slot_dim=6, image_size=(8, 8), dense_grid=(2, 3)),),
                     mask_size=(4, 7))
    shapes = camera_array_shapes(spec, spec.cameras[0])
    assert shapes[("scene", "feature")] == ((5, 5), np.float16)
    assert shapes[("parts", "box")] == ((5, 6, 4), np.float32)
    assert shapes[("objects", "mask")] == ((5, 2, 4, 7), np.bool_)
    assert shapes[("parts", "parent")] == ((5, 6), np.int16)
    assert shapes[("dense", "feature")] == ((5, 2, 3, 6), np.float16)
    no_dense = CameraSpec("top", scene_dim=5, slot_dim=6, image_size=(8, 8))
    assert ("dense", "feature") not in camera_array_shapes(spec, no_dense) and len(camera_array_shapes(spec, no_dense)) == 11
