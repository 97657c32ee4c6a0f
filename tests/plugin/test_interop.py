"""One checkpoint layout for `hodor train` and lerobot-train: a `hodor train` checkpoint loads in LeRobot as
`--policy.path` does, and a lerobot-train checkpoint loads with hodor_train's loader (the one `hodor eval` uses);
either way the actions are those of the original loader on the same frames."""

import json

import numpy as np
import pytest
import torch

from hodor_schemas import HodorError, open_cache, read_tree
from hodor_train import policy as hodor_policy
from hodor_train.config import PolicyConfig

torch.set_num_threads(1)

TINY_TRAIN = ["--steps", "4", "--batch-size", "4", "--width", "32", "--heads", "2", "--hidden", "32", "--val-fraction", "0",
              "--device", "cpu", "--read-workers", "0", "--no-progress"]


def lerobot_load(path):
    """(policy, pre-processor, post-processor) as lerobot-eval loads `--policy.path=path`."""
    import lerobot_policy_hodor  # noqa: F401  (registers `hodor`, as lerobot's scripts do at start-up)
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    config = PreTrainedConfig.from_pretrained(path)
    policy = get_policy_class("hodor").from_pretrained(path, config=config)
    pre, post = make_pre_post_processors(config, pretrained_path=str(path))
    return policy, pre, post


def assert_acts_alike(lerobot_policy, pre, post, reference, toy):
    """The LeRobot policy on the raw frames of both toy episodes acts as `reference` (a hodor_train SlotTreePolicy) on
    their cached trees, frame after frame (action chunks queued alike)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    # PyAV decodes as precompute does, so the online trees equal the cached ones.
    ds = LeRobotDataset(toy.repo_id, root=toy.dataset, video_backend="pyav")
    root = open_cache(toy.cache)
    cameras = [cam.key for cam in reference.config.cameras]
    for episode in (0, 1):
        lerobot_policy.reset()
        reference.reset()
        for index in range(int(ds.meta.episodes[episode]["dataset_from_index"]), int(ds.meta.episodes[episode]["dataset_to_index"])):
            item = ds[index]
            got = post(lerobot_policy.select_action(pre(item)))[0].numpy()  # (A,)
            trees = {cam: read_tree(root, cam, slice(index, index + 1)).frame(0) for cam in cameras}  # cache row = index
            expected = reference.select_action(trees, item["observation.state"].numpy())  # (A,)
            np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6, err_msg=f"frame {index}")


@pytest.mark.slow
def test_a_hodor_train_checkpoint_acts_in_lerobot(toy, cli, tmp_path):
    run = tmp_path / "run"
    code, _, err = cli("train", "--cache", toy.cache, "--out", run, "--objects", "blue bowl", "--horizon", "2", *TINY_TRAIN)
    assert code == 0, err
    checkpoint = run / "checkpoints" / "last"
    policy, pre, post = lerobot_load(checkpoint)
    reference = hodor_policy.SlotTreePolicy.from_pretrained(checkpoint)
    assert policy.model.config == reference.config
    assert policy.config.objects == "blue bowl" and policy.config.horizon == 2 and policy.config.cache == str(toy.cache.resolve())
    assert policy.config.encoder == reference.metadata["encoder"] and policy.config.for_results is False
    assert_acts_alike(policy, pre, post, reference, toy)


@pytest.mark.slow
def test_a_lerobot_checkpoint_acts_in_hodor(trained, toy):
    path = trained / "checkpoints" / "last" / "pretrained_model"
    policy, pre, post = lerobot_load(path)
    reference = hodor_policy.SlotTreePolicy.from_pretrained(path)  # what hodor eval's load_policy reads
    assert reference.config == policy.model.config
    assert reference.metadata["encoder"] == policy.config.encoder and reference.metadata["for_results"] is False
    assert "never report it" in reference.metadata["not_a_result"]
    assert_acts_alike(policy, pre, post, reference, toy)


def test_a_lerobot_checkpoint_is_a_hodor_checkpoint(toy, plugin_policy, tmp_path):
    from lerobot.configs import PreTrainedConfig

    policy = plugin_policy(toy.dataset, toy.cache, levels="scene", cameras="wrist")
    policy.save_pretrained(tmp_path / "policy")
    config = json.loads((tmp_path / "policy" / "config.json").read_text())
    assert config["type"] == "hodor" and config["format"] == "hodor-policy"
    assert PolicyConfig.from_dict(config["policy"]) == policy.model.config
    loaded = hodor_policy.SlotTreePolicy.from_pretrained(tmp_path / "policy")
    for name, tensor in policy.model.state_dict().items():
        assert torch.equal(loaded.state_dict()[name], tensor), name
    # Read back by LeRobot, the hodor keys are set aside and the settings are as saved.
    again = PreTrainedConfig.from_pretrained(tmp_path / "policy")
    assert (again.levels, again.cameras, again.cache_spec) == ("scene", "wrist", policy.config.cache_spec)


def test_per_camera_levels_do_not_load_in_lerobot(toy, cli, tmp_path):
    from lerobot.configs import PreTrainedConfig

    import lerobot_policy_hodor  # noqa: F401

    run = tmp_path / "run"
    code, _, err = cli("train", "--cache", toy.cache, "--out", run, "--camera-levels", "wrist=scene", *TINY_TRAIN)
    assert code == 0, err
    with pytest.raises(HodorError, match="cannot express: evaluate it with `hodor eval`"):
        PreTrainedConfig.from_pretrained(run / "checkpoints" / "last")
