"""`--tracker sam2` end to end: precompute writes a cache whose record names the tracker, the online encoder rebuilt
from that record gives the slots precompute wrote, and settings written before the tracker was a choice still load
(bad tracker options: tests/test_user_errors.py).

Plumbing only: the models are the tiny randomly initialised ones (`--preset tiny-random`), SAM 2 included.
"""

import dataclasses

import numpy as np
import pytest
import torch

from hodor_pre import lerobot_io
from hodor_pre.model_ids import SAM2_BASE_PLUS
from hodor_pre.online import OnlineEncoder
from hodor_pre.precompute_config import PrecomputeConfig, resolve_config
from hodor_pre.stage_configs import TrackerConfig
from hodor_schemas import EncoderRecord, open_cache, read_tree
from hodor_testing.toy_dataset import ToyDatasetConfig, write_toy_dataset

TOP, WRIST = "observation.images.top", "observation.images.wrist"
ARGS = ["--preset", "tiny-random", "--tracker", "sam2", "--objects", "red block,blue bowl", "--redetect-every", "2"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_toy_dataset(tmp_path_factory.mktemp("sam2") / "ds", ToyDatasetConfig(episode_lengths=(4, 3), image_size=48))


@pytest.fixture(scope="module")
def cache(dataset, tmp_path_factory, cli):
    out = tmp_path_factory.mktemp("sam2") / "cache.zarr"
    code, stdout, stderr = cli("precompute", "--dataset", dataset, "--out", out, *ARGS)
    assert code == 0, stderr
    assert "not a result" in stdout  # a tiny random SAM 2 makes no result either
    return out


def test_the_cache_is_complete_and_its_record_names_the_tracker(cache):
    root = open_cache(cache)  # complete, readable by this version
    record = EncoderRecord.from_dict(root.attrs)
    assert record.tracker == "sam2" and record.config["sam2_model"] == "tiny-random"
    assert record.models["tracker"] == {"id": "tiny-random", "seed": 3}
    assert record.cameras == (TOP, WRIST) and record.for_results is False
    for cam in (TOP, WRIST):
        tree = read_tree(root, cam, slice(0, 7), masks=True)
        assert tree.object_valid.shape == (7, 2) and tree.object_mask.shape[:2] == (7, 2)
        assert tree.object_valid.any()
        # A valid slot has a mask and a box; an invalid one neither.
        np.testing.assert_array_equal(tree.object_valid, tree.object_mask.reshape(7, 2, -1).any(-1))
        assert not tree.object_box[~tree.object_valid].any()


def test_the_online_encoder_rebuilt_from_the_record_gives_the_cached_slots(cache, dataset):
    root = open_cache(cache)
    # The online encoder encodes one camera; each camera's slots are computed on their own, so the record narrowed to
    # one camera rebuilds that camera's encoder.
    record = dataclasses.replace(EncoderRecord.from_dict(root.attrs), cameras=(TOP,))
    encoder = OnlineEncoder(record)
    assert encoder.pipeline.models["tracker"] == record.models["tracker"]
    src = lerobot_io.open_lerobot(str(dataset), None, [0], [TOP])
    frames = lerobot_io.decode_frames(src, 0, TOP, root["frames/timestamp"][0:4])  # (4, H, W, 3)
    stored = read_tree(root, TOP, slice(0, 4), masks=True)
    torch.manual_seed(record.config["seed"] + 0)  # as precompute seeds episode 0
    trees = [encoder.reset(frames[0], root.attrs["episode_tasks"][0])] + [encoder.step(f) for f in frames[1:]]
    for t, tree in enumerate(trees):
        got, ref = tree[TOP], stored.frame(t)
        for name in ("object_valid", "object_mask", "part_valid", "part_parent", "part_mask"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=f"{name} of frame {t}")
        for name in ("object_box", "part_box"):
            np.testing.assert_allclose(getattr(got, name), getattr(ref, name), atol=1e-6, err_msg=f"{name} of frame {t}")
        for name in ("scene_feature", "object_feature", "part_feature"):  # stored as float16, batched over frames
            value = getattr(got, name).astype(np.float16).astype(np.float32)
            np.testing.assert_allclose(value, getattr(ref, name).astype(np.float32), rtol=2e-3, atol=2e-3, err_msg=f"{name} of frame {t}")
    assert stored.object_valid[1:].any()  # tracked frames with real slots are compared, re-detected frame 2 among them


def test_presets_choose_the_tracker_and_old_settings_mean_label_propagation():
    assert resolve_config("paper", {}).tracker == "sam2" and resolve_config("paper", {}).sam2_model == SAM2_BASE_PLUS
    assert resolve_config("tiny-random", {}).tracker == "propagate" and resolve_config("offline", {}).tracker == "propagate"
    assert not resolve_config("paper", {"sam2_model": "tiny-random"}).for_results
    assert resolve_config("paper", {"sam2_model": "tiny-random", "tracker": "propagate"}).for_results
    new = resolve_config("paper", {}).to_dict()
    assert PrecomputeConfig.from_dict(new) == resolve_config("paper", {})
    # Written before the tracker was a choice: `tracker` held label propagation's settings, and no sam2_model.
    old = {k: v for k, v in PrecomputeConfig().to_dict().items() if k not in ("tracker", "propagation", "sam2_model")}
    old["tracker"] = dataclasses.asdict(TrackerConfig(topk=3))
    cfg = PrecomputeConfig.from_dict(old)
    assert cfg.tracker == "propagate" and cfg.propagation == TrackerConfig(topk=3)
    assert EncoderRecord(config=old, models={}, entities=(), cameras=(), max_parts=1, mask_size=(8, 8), feature_dims={}).tracker == "propagate"
