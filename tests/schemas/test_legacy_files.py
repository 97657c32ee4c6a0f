"""A cache and a checkpoint written by an earlier release (schema version 1, checkpoint format 1) still load,
train, and rebuild their encoder.

`tests/data/legacy_v1/` holds what the earlier release wrote, unchanged: a two-episode toy LeRobot dataset
(`dataset/`), its cache made with `hodor precompute --preset tiny-random --cameras observation.images.top
--mask-size 8` (`cache.zarr/`) and a checkpoint of `hodor train --steps 2 --width 16 --heads 2 --hidden 16`
on it (`checkpoint/`). The online encoder rebuilt from the checkpoint's encoder record must reproduce the
slots stored in the cache: tiny-random models are seeded, so the same record gives the same models.
"""

from pathlib import Path

import numpy as np
import torch

from hodor_schemas import EncoderRecord, open_cache, read_tree, spec_from_cache

LEGACY = Path(__file__).parent.parent / "data" / "legacy_v1"
CAMERA = "observation.images.top"


def test_legacy_cache_opens_and_trains(cli, tmp_path):
    root = open_cache(LEGACY / "cache.zarr")
    spec = spec_from_cache(root)
    assert spec.entities == ("red block", "blue bowl", "green block") and spec.lengths == (4, 3)
    record = EncoderRecord.from_dict(root.attrs)
    assert record.cameras == (CAMERA,) and record.objects_mode == "task" and record.for_results is False
    assert record.config["preset"] == "tiny-random" and record.input_size_of(record.cameras[0]) == (224, 224)
    tree = read_tree(root, CAMERA, slice(0, 7), masks=True)
    assert tree.object_valid.shape == (7, 3) and tree.object_mask.shape == (7, 3, 8, 8)
    code, _, err = cli("train", "--cache", LEGACY / "cache.zarr", "--out", tmp_path / "run", "--steps", "1", "--batch-size", "4",
                       "--width", "16", "--heads", "2", "--hidden", "16", "--device", "cpu")
    assert code == 0, err


def test_legacy_checkpoint_rebuilds_the_encoder_of_its_cache():
    from hodor_pre import lerobot_io
    from hodor_pre.online import OnlineEncoder
    from hodor_train.policy import HodorPolicy

    policy = HodorPolicy.from_pretrained(LEGACY / "checkpoint")
    record = EncoderRecord.from_dict(policy.metadata["encoder"])
    assert record.entities == ("red block", "blue bowl", "green block")
    encoder = OnlineEncoder(record)

    root = open_cache(LEGACY / "cache.zarr")
    src = lerobot_io.open_lerobot(str(LEGACY / "dataset"), None, [0], [CAMERA])
    frames = lerobot_io.decode_frames(src, 0, CAMERA, root["frames/timestamp"][0:4])  # (4, H, W, 3)
    stored = read_tree(root, CAMERA, slice(0, 4), masks=True)
    torch.manual_seed(record.config["seed"] + 0)  # precompute seeds each episode so
    trees = [encoder.reset(frames[0], root.attrs["episode_tasks"][0])] + [encoder.step(f) for f in frames[1:]]
    for t, tree in enumerate(trees):
        got, ref = tree[CAMERA], stored.frame(t)
        for name in ("object_valid", "object_mask", "part_valid", "part_parent", "part_mask"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=f"{name} of frame {t}")
        for name in ("object_box", "part_box", "scene_box"):
            np.testing.assert_allclose(getattr(got, name), getattr(ref, name), atol=1e-6, err_msg=f"{name} of frame {t}")
        for name in ("scene_feature", "object_feature", "part_feature"):
            value = getattr(got, name).astype(np.float16).astype(np.float32)
            np.testing.assert_allclose(value, getattr(ref, name).astype(np.float32), rtol=2e-3, atol=2e-3, err_msg=f"{name} of frame {t}")
    assert stored.object_valid.any() and stored.part_valid.any()  # the comparison covers real slots
    action = policy.select_action(trees[0], np.zeros(7, np.float32))
    assert action.shape == (7,) and np.isfinite(action).all()
