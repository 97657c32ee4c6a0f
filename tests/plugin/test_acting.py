"""Acting from raw observations: a lerobot-train checkpoint, loaded through LeRobot's factory, encodes camera
frames online with the cache's encoder and acts as hodor_train's model acts on the cached trees."""

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from hodor_schemas import open_cache, read_tree
from hodor_train import policy as hodor_policy

torch.set_num_threads(1)


def load(trained):
    """(policy, pre-processor, post-processor) of the run's last checkpoint, as LeRobot's scripts load them."""
    import lerobot_policy_hodor  # noqa: F401  (registers `hodor`, as lerobot's scripts do at start-up)
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    path = trained / "checkpoints" / "last" / "pretrained_model"
    policy = get_policy_class("hodor").from_pretrained(path)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(path))
    return policy, pre, post


def dataset(toy):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    # PyAV decodes as precompute does, so the online trees equal the cached ones (another decoder may round
    # a pixel differently).
    return LeRobotDataset(toy.repo_id, root=toy.dataset, video_backend="pyav")


@pytest.mark.slow
def test_select_action_on_a_raw_dataset_item(trained, toy):
    policy, pre, post = load(trained)
    assert isinstance(policy.model, hodor_policy.HodorPolicy)
    item = dataset(toy)[0]
    assert item["observation.images.top"].shape == (3, 40, 40) and item["observation.images.wrist"].shape == (3, 32, 32)
    policy.reset()
    action = post(policy.select_action(pre(item)))
    assert action.shape == (1, 7) and torch.isfinite(action).all()


@pytest.mark.slow
def test_actions_equal_hodor_trains_on_the_cached_trees(trained, toy):
    policy, pre, post = load(trained)
    path = trained / "checkpoints" / "last" / "pretrained_model" / "model.safetensors"
    model = hodor_policy.HodorPolicy(policy.model.config)
    model.load_state_dict({k.removeprefix("model."): v for k, v in load_file(str(path)).items()})
    model.eval()
    root = open_cache(toy.cache)
    cameras = [cam.key for cam in model.config.cameras]
    ds = dataset(toy)
    for episode in (0, 1):  # reset() starts the second episode's encoding afresh
        policy.reset()
        for index in range(int(ds.meta.episodes[episode]["dataset_from_index"]), int(ds.meta.episodes[episode]["dataset_to_index"])):
            item = ds[index]
            got = post(policy.select_action(pre(item)))[0].numpy()  # (A,)
            trees = {cam: read_tree(root, cam, slice(index, index + 1)).frame(0) for cam in cameras}  # cache row = index
            model.reset()
            expected = model.select_action(trees, item["observation.state"].numpy())  # (A,)
            np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6, err_msg=f"frame {index}")
