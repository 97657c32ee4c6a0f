"""A cache and a checkpoint written by an earlier release (schema version 1, checkpoint format 1) still load and
train; the checkpoint's encoder, tracked by the earlier label propagation, is refused online.

`tests/data/legacy_v1/` holds what the earlier release wrote, unchanged: a two-episode toy LeRobot dataset
(`dataset/`), its cache made with `hodor precompute --preset tiny-random --cameras observation.images.top
--mask-size 8` (`cache.zarr/`) and a checkpoint of `hodor train --steps 2 --width 16 --heads 2 --hidden 16`
on it (`checkpoint/`). That release tracked masks by patch-level label propagation; labels are now carried per
pixel, so the online encoder could not reproduce the cache's masks and refuses the record with the fix.
"""

from pathlib import Path

import numpy as np
import pytest

from hodor_schemas import EncoderRecord, HodorError, open_cache, read_tree, spec_from_cache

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


def test_legacy_checkpoint_tracked_by_the_earlier_propagation_is_refused_online():
    from hodor_pre.online import OnlineEncoder
    from hodor_train.policy import SlotTreePolicy

    policy = SlotTreePolicy.from_pretrained(LEGACY / "checkpoint")
    record = EncoderRecord.from_dict(policy.metadata["encoder"])
    assert record.entities == ("red block", "blue bowl", "green block") and record.tracker == "propagate"
    with pytest.raises(HodorError, match="earlier, patch-level label propagation.*precompute the cache again"):
        OnlineEncoder(record)
    # The checkpoint itself still acts on its cache's trees.
    stored = read_tree(open_cache(LEGACY / "cache.zarr"), CAMERA, slice(0, 1), masks=True)
    action = policy.select_action({CAMERA: stored.frame(0)}, np.zeros(7, np.float32))
    assert action.shape == (7,) and np.isfinite(action).all()
