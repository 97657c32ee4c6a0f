"""The cache dataset: split, targets, frame order, streaming, normalisation, cache errors."""

import numpy as np
import pytest
import torch
import zarr

from hodor_schemas import CacheError
from hodor_testing.synthetic_cache import make_synthetic_cache
from hodor_train.data import BatchOrder, CacheData, action_targets, open_training_cache, split_episodes
from hodor_train.normalize import Normalizer
from hodor_train.train import train


def test_split_is_by_episode_and_seeded():
    train, val = split_episodes(10, 0.2, seed=3)
    assert len(val) == 2 and sorted([*train, *val]) == list(range(10))
    again_train, again_val = split_episodes(10, 0.2, seed=3)
    assert np.array_equal(train, again_train) and np.array_equal(val, again_val)
    assert any(not np.array_equal(split_episodes(10, 0.2, seed=s)[1], val) for s in range(4, 10))
    assert len(split_episodes(3, 0.01, seed=0)[1]) == 1 and len(split_episodes(3, 0.0, seed=0)[1]) == 0
    assert [len(part) for part in split_episodes(1, 0.5, seed=0)] == [1, 0]


def test_action_targets_stop_at_episode_ends():
    rows, pad = action_targets(np.array([0, 3]), np.array([3, 2]), horizon=3)
    np.testing.assert_array_equal(rows, [[0, 1, 2], [1, 2, 2], [2, 2, 2], [3, 4, 4], [4, 4, 4]])
    np.testing.assert_array_equal(pad, [[0, 0, 0], [0, 0, 1], [0, 1, 1], [0, 0, 1], [0, 1, 1]])


def test_batch_order_covers_each_epoch_and_is_a_function_of_the_step():
    rows = np.concatenate([np.arange(0, 40), np.arange(50, 95)])
    order = BatchOrder(rows, seed=1, block_frames=8, shuffle_blocks=3)
    first = np.concatenate(order.epoch(0))
    assert sorted(first) == sorted(rows) and not np.array_equal(first, np.sort(rows))
    windows = order.windows(0)
    stream = np.concatenate([next(windows) for _ in range(12)])
    windows = order.windows(100)
    np.testing.assert_array_equal(np.concatenate([next(windows) for _ in range(8)])[:50], stream[100:150])


def _equal_batches(a, b):
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], dict):
            _equal_batches(a[key], b[key])
        else:
            assert torch.equal(a[key], b[key]), key


def test_memory_and_stream_give_the_same_batches_from_any_step(small_cache, tmp_path, configs):
    cfg, policy_cfg = configs(small_cache, tmp_path, policy={"horizon": 3}, block_frames=4, shuffle_blocks=2)
    root = open_training_cache(small_cache)
    memory = CacheData(root, policy_cfg, cfg)
    cfg.load, cfg.read_workers = "stream", 2  # reader processes, as on a machine with more cores
    stream = CacheData(root, policy_cfg, cfg)
    assert memory.in_memory and not stream.in_memory
    with memory.train_batches(0) as m, stream.train_batches(0) as s, stream.train_batches(5) as later:
        from_start = [next(m) for _ in range(9)]
        for i, batch in enumerate(from_start):
            _equal_batches(batch, next(s))
            if i >= 5:
                _equal_batches(batch, next(later))
    for a, b in zip(memory.val_batches(), stream.val_batches()):
        _equal_batches(a, b)
    stream.close()
    batch = from_start[0]
    cam = batch["trees"]["observation.images.top"]
    assert cam["object_feature"].dtype == torch.float16 and batch["action"].shape == (16, 3, 7) and batch["state"].shape == (16, 7)
    assert set(np.unique(memory.train_rows)).isdisjoint(memory.val_rows)


@pytest.mark.parametrize("mode", ["mean_std", "min_max"])
def test_normalizer_round_trips_and_keeps_constant_dims_finite(mode):
    x = np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)
    x[:, 2] = 4.0
    stats = {"mean": x.mean(0), "std": x.std(0), "min": x.min(0), "max": x.max(0)}
    norm = Normalizer(3)
    norm.set_stats(stats, mode)
    y = norm(torch.from_numpy(x))
    assert torch.isfinite(y).all()
    if mode == "min_max":
        assert y[:, :2].min() >= -1 - 1e-6 and y[:, :2].max() <= 1 + 1e-6
    else:
        torch.testing.assert_close(y[:, :2].std(0, unbiased=False), torch.ones(2))
    torch.testing.assert_close(norm.unnormalize(y), torch.from_numpy(x))


def test_bad_caches_raise_one_line_errors(tmp_path):
    with pytest.raises(CacheError, match="does not exist") as err:
        open_training_cache(tmp_path / "missing.zarr")
    path = make_synthetic_cache(tmp_path / "c.zarr", lengths=(3, 2))
    root = zarr.open_group(str(path), mode="r+")
    root.attrs["schema_version"] = 99
    with pytest.raises(CacheError, match="schema version 99"):
        open_training_cache(path)
    root.attrs["schema_version"] = 1
    del root["frames/action"]
    with pytest.raises(CacheError, match="has no actions") as err:
        open_training_cache(path)
    assert "\n" not in str(err.value)


def test_episode_subset_is_split_and_read(small_cache, configs, tmp_path):
    train_cfg, policy_cfg = configs(small_cache, tmp_path / "r", episodes=(1, 3, 4), val_fraction=0.0)
    data = CacheData(open_training_cache(small_cache), policy_cfg, train_cfg)
    root = open_training_cache(small_cache)
    starts, lengths = root["episodes/start"][:], root["episodes/length"][:]
    expected = np.concatenate([np.arange(starts[p], starts[p] + lengths[p]) for p in (1, 3, 4)])
    np.testing.assert_array_equal(np.sort(data.train_rows), expected)
    assert len(data.val_rows) == 0


def test_unknown_episode_in_subset(small_cache, configs, tmp_path):
    train_cfg, policy_cfg = configs(small_cache, tmp_path / "r", episodes=(1, 99))
    with pytest.raises(CacheError, match="99"):
        CacheData(open_training_cache(small_cache), policy_cfg, train_cfg)
    # Training on it stops before its first step and leaves no run folder behind; a folder that was there stays.
    with pytest.raises(CacheError, match="99"):
        train(train_cfg, policy_cfg, progress=False, log=lambda message: None)
    assert not (tmp_path / "r").exists()
    (tmp_path / "r").mkdir()
    with pytest.raises(CacheError, match="99"):
        train(train_cfg, policy_cfg, progress=False, log=lambda message: None)
    assert (tmp_path / "r").is_dir()
