"""Acting from raw observations: a lerobot-train checkpoint, loaded through LeRobot's factory, encodes camera
frames online with the cache's encoder (that it acts as hodor_train's model acts on the cached trees: test_interop)."""

import pytest
import torch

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
    assert isinstance(policy.model, hodor_policy.SlotTreePolicy)
    # The encoder's models are loaded with the policy: the first control tick does not wait for them.
    assert set(policy.observations.encoders) == {"observation.images.top", "observation.images.wrist"}
    item = dataset(toy)[0]
    assert item["observation.images.top"].shape == (3, 40, 40) and item["observation.images.wrist"].shape == (3, 32, 32)
    policy.reset()
    action = post(policy.select_action(pre(item)))
    assert action.shape == (1, 7) and torch.isfinite(action).all()
