"""Training through LeRobot: lerobot-train writes checkpoints, and the batches, normalisation and learning
rates of the plugin are those of `hodor train` on the same cache."""

import json
import shutil
from contextlib import chdir

import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

from hodor_schemas import read_tree
from hodor_train.config import TrainConfig
from hodor_train.data import normalization_stats, open_training_cache
from hodor_train.train import lr_at

torch.set_num_threads(1)


def test_lerobot_batches_read_the_cached_trees_of_their_frames(toy, plugin_policy):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    policy = plugin_policy(toy.dataset, toy.cache, horizon=2).eval()  # eval: no dropout, so the two losses can be compared
    pre, _ = make_pre_post_processors(policy.config)
    dataset = LeRobotDataset(toy.repo_id, root=toy.dataset)
    index = [3, 0, 6, 4]  # the last frame of each episode has a padded second target
    batch = pre(default_collate([dataset[i] for i in index]))
    trees = policy.frames.batch(batch["index"], batch["episode_index"])
    root = open_training_cache(toy.cache)
    rows = np.array(index)  # the cache holds every episode of the dataset, in order
    for cam in policy.model.config.cameras:
        cached = read_tree(root, cam.key)
        np.testing.assert_array_equal(trees["trees"][cam.key]["object_feature"].numpy(), cached.object_feature[rows])
        np.testing.assert_array_equal(trees["trees"][cam.key]["part_parent"].numpy(), cached.part_parent[rows])
    actions = root["frames/action"][:]
    np.testing.assert_array_equal(trees["action"].numpy(), actions[[[3, 3], [0, 1], [6, 6], [4, 5]]])
    assert trees["action_is_pad"].tolist() == [[False, True], [False, False], [False, True], [False, False]]
    loss, _ = policy(batch)
    expected, _ = policy.model(trees)
    assert torch.isfinite(loss) and loss.item() == pytest.approx(expected.item())


def test_normalisation_is_the_caches(toy, plugin_policy):
    policy = plugin_policy(toy.dataset, toy.cache)
    stats = normalization_stats(open_training_cache(toy.cache), ())
    np.testing.assert_allclose(policy.model.action_norm.shift.numpy(), stats["action"]["mean"], rtol=1e-6)
    np.testing.assert_allclose(policy.model.state_norm.scale.numpy(), stats["state"]["std"], rtol=1e-6)


def test_a_checkpoint_fine_tunes_on_another_datasets_cache(toy, plugin_policy, cli, tmp_path):
    """`lerobot-train --policy.path=P --policy.cache=NEW` on another dataset: the checkpoint's weights, the new
    cache's inputs record, statistics and frames; the cache is recorded as it was given."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from hodor_testing.toy_dataset import ToyDatasetConfig, write_toy_dataset

    first = plugin_policy(toy.dataset, toy.cache)
    first.save_pretrained(tmp_path / "policy")
    other = write_toy_dataset(tmp_path / "other", ToyDatasetConfig(episode_lengths=(5, 6, 3), image_size=40, image_camera_size=32, seed=7))
    code, _, err = cli("precompute", "--dataset", other, "--out", tmp_path / "other.zarr", *toy.precompute)
    assert code == 0, err
    config = PreTrainedConfig.from_pretrained(tmp_path / "policy", cli_overrides=["--cache=other.zarr"])
    config.pretrained_path = tmp_path / "policy"  # as lerobot-train sets it from --policy.path
    with chdir(tmp_path):  # the cache given relative to where lerobot-train runs
        tuned = make_policy(config, ds_meta=LeRobotDatasetMetadata(toy.repo_id, root=other))
    fresh = plugin_policy(other, tmp_path / "other.zarr")
    stats = normalization_stats(open_training_cache(tmp_path / "other.zarr"), ())
    np.testing.assert_allclose(tuned.model.action_norm.shift.numpy(), stats["action"]["mean"], rtol=1e-6)
    assert not np.allclose(stats["action"]["mean"], normalization_stats(open_training_cache(toy.cache), ())["action"]["mean"])
    for name, value in first.model.state_dict().items():
        expected = fresh.model.state_dict()[name] if "_norm" in name else value
        torch.testing.assert_close(tuned.model.state_dict()[name], expected, msg=name)
    assert tuned.config.cache == "other.zarr" and tuned.config.cache_spec == fresh.config.cache_spec != first.config.cache_spec
    assert len(tuned.frames.rows) == 14  # the new dataset's frames


def test_inputs_are_the_cameras_and_state_the_model_reads(toy, plugin_policy):
    policy = plugin_policy(toy.dataset, toy.cache, cameras="wrist")
    assert {k: tuple(f.shape) for k, f in policy.config.input_features.items()} == {
        "observation.images.wrist": (3, 32, 32), "observation.state": (7,),
    }
    assert tuple(policy.config.output_features["action"].shape) == (7,)


def test_schedule_is_hodor_trains():
    from lerobot_policy_hodor.configuration_hodor import HodorSchedulerConfig

    optimizer = torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))], lr=1e-3)
    scheduler = HodorSchedulerConfig(num_warmup_steps=5, min_lr_ratio=0.2).build(optimizer, 50)
    rates = []
    for _ in range(50):
        rates.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    expected = [lr_at(step, TrainConfig(cache="", out="", steps=50, lr=1e-3, warmup_steps=5, min_lr_ratio=0.2)) for step in range(1, 51)]
    np.testing.assert_allclose(rates, expected, rtol=1e-9)


@pytest.mark.slow
def test_lerobot_train_writes_checkpoints(trained):
    checkpoints = sorted(p.parent for p in trained.glob("checkpoints/*/pretrained_model"))
    assert checkpoints, "no checkpoint"
    for folder in checkpoints:
        model = folder / "pretrained_model"
        assert (model / "model.safetensors").is_file() and (model / "config.json").is_file()
    config = json.loads((trained / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert config["type"] == "hodor" and config["encoder"]["preset"] == "tiny-random"
    assert json.loads((trained / "checkpoints" / "last" / "training_state" / "training_step.json").read_text())["step"] == 20


@pytest.mark.slow
def test_lerobot_train_resumes(trained, lerobot_train, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(trained, run, symlinks=True)  # checkpoints/last is a link lerobot-train moves
    result = lerobot_train(f"--config_path={run}/checkpoints/last/pretrained_model/train_config.json", "--resume=true",
                           "--steps=30", f"--output_dir={run}")
    assert result.returncode == 0, result.stderr[-3000:]
    assert json.loads((run / "checkpoints" / "last" / "training_state" / "training_step.json").read_text())["step"] == 30


def test_training_dataset_decodes_no_video(toy, plugin_policy, monkeypatch):
    import lerobot.datasets.dataset_reader as dataset_reader
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    dataset = LeRobotDataset(toy.repo_id, root=toy.dataset)  # as lerobot-train makes it, before the policy
    video, image = "observation.images.top", "observation.images.wrist"
    assert video in dataset[5] and image in dataset[5]
    policy = plugin_policy(dataset.meta, toy.cache).eval()

    def no_decoding(*args, **kwargs):
        raise AssertionError("a video was decoded")

    monkeypatch.setattr(dataset_reader, "decode_video_frames", no_decoding)
    items = [dataset[i] for i in (5, 1)]
    assert video not in items[0] and image in items[0]  # the image camera is a column of the table
    assert video in policy.config.input_features  # what select_action reads is unchanged
    pre, _ = make_pre_post_processors(policy.config)
    batch = pre(default_collate(items))
    loss, _ = policy(batch)
    expected, _ = policy.model(policy.frames.batch(torch.tensor([5, 1]), batch["episode_index"]))
    assert loss.item() == pytest.approx(expected.item())
