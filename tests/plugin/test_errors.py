"""Bad input to the plugin is a one-line HodorError naming the fix: no cache, a cache of another dataset, settings
a checkpoint cannot rebuild; and lerobot-train prints it without a traceback."""

import pytest
import torch

from hodor_schemas import HodorError

torch.set_num_threads(1)


def test_training_without_a_cache(toy, plugin_policy):
    with pytest.raises(HodorError, match="has no cache in .*hodor: make one with `hodor precompute --dataset"):
        plugin_policy(toy.dataset, None)


def test_the_cache_beside_the_dataset_is_found(toy, plugin_policy, cli, tmp_path):
    """`hodor precompute --dataset ROOT` without --out writes ROOT/hodor/<preset>.zarr, where the policy finds it
    when no cache is named; a second cache there makes it ask which."""
    import shutil

    root = tmp_path / "ds"
    shutil.copytree(toy.dataset, root)
    code, out, err = cli("precompute", "--dataset", root, "--preset", "tiny-random", "--objects", "red block,blue bowl", "--input-size", "56")
    assert code == 0, err
    assert (root / "hodor" / "tiny-random.zarr").is_dir() and str(root / "hodor" / "tiny-random.zarr") in out
    policy = plugin_policy(root, None)
    assert policy.config.cache == str(root / "hodor" / "tiny-random.zarr")
    shutil.copytree(root / "hodor" / "tiny-random.zarr", root / "hodor" / "other.zarr")
    with pytest.raises(HodorError, match=r"has 2 caches \(other.zarr, tiny-random.zarr\): name the one"):
        plugin_policy(root, None)


def test_a_cache_that_does_not_exist(toy, plugin_policy, tmp_path):
    with pytest.raises(HodorError, match="does not exist: make one with `hodor precompute"):
        plugin_policy(toy.dataset, tmp_path / "none.zarr")


def test_a_cache_of_another_dataset(toy, plugin_policy, tmp_path):
    from hodor_testing.toy_dataset import ToyDatasetConfig, write_toy_dataset

    other = write_toy_dataset(tmp_path / "other", ToyDatasetConfig(episode_lengths=(3, 4), image_size=32))
    with pytest.raises(HodorError, match="is not of this dataset: its episode 0 has 4 frames, 3 in the dataset"):
        plugin_policy(other, toy.cache)


def test_settings_refused_before_the_dataset_opens():
    import lerobot_policy_hodor

    with pytest.raises(HodorError, match="unknown levels"):
        lerobot_policy_hodor.HodorConfig(levels="objects,hands", device="cpu")
    with pytest.raises(HodorError, match="normalization_mapping must stay empty"):
        lerobot_policy_hodor.HodorConfig(normalization_mapping={"STATE": "MEAN_STD"}, device="cpu")
    # draccus shows these inside its own message, past the error hook: they name LeRobot's options themselves.
    with pytest.raises(HodorError, match=r"^--policy\.lr must be positive and --policy\.min_lr_ratio in \[0, 1\]$"):
        lerobot_policy_hodor.HodorConfig(lr=-1.0, device="cpu")


def test_settings_the_checkpoint_cannot_rebuild(toy, plugin_policy, tmp_path):
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class

    plugin_policy(toy.dataset, toy.cache).save_pretrained(tmp_path / "policy")
    for override in ("--width=64", "--levels=scene"):
        config = PreTrainedConfig.from_pretrained(tmp_path / "policy", cli_overrides=[override])
        with pytest.raises(HodorError, match="holds the weights of another policy"):
            get_policy_class("hodor").from_pretrained(tmp_path / "policy", config=config)


def test_fine_tuning_on_a_cache_of_other_inputs(toy, plugin_policy, cli, tmp_path):
    from lerobot.configs import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    plugin_policy(toy.dataset, toy.cache).save_pretrained(tmp_path / "policy")
    settings = list(toy.precompute)
    settings[settings.index("--objects") + 1] = "red block"  # one entity instead of two
    code, _, err = cli("precompute", "--dataset", toy.dataset, "--out", tmp_path / "one.zarr", *settings)
    assert code == 0, err
    config = PreTrainedConfig.from_pretrained(tmp_path / "policy", cli_overrides=[f"--cache={tmp_path / 'one.zarr'}"])
    config.pretrained_path = tmp_path / "policy"
    with pytest.raises(HodorError, match=r"gives the policy other inputs than the cache it was trained on \(num_objects differ\): fine-tune on"):
        make_policy(config, ds_meta=LeRobotDatasetMetadata(toy.repo_id, root=toy.dataset))


def test_an_observation_without_a_camera_the_policy_reads(toy, plugin_policy):
    policy = plugin_policy(toy.dataset, toy.cache).eval()
    batch = {"observation.images.wrist": torch.rand(1, 3, 32, 32), "observation.state": torch.zeros(1, 7), "task": ["t"]}
    with pytest.raises(HodorError, match=r"the observation has no observation.images.top \(its cameras: observation.images.wrist\), "
                                         "which this policy reads: .*--rename_map"):
        policy.select_action(batch)


@pytest.mark.slow
def test_lerobot_train_prints_one_line(toy, lerobot_train, tmp_path):
    args = [a for a in toy.train_args(tmp_path / "run") if not a.startswith("--policy.cache")]
    result = lerobot_train(*args)
    assert result.returncode == 1
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith(f"error: the dataset {toy.dataset} has no cache in")
