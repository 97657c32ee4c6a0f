"""Shared fixtures of the training tests: small synthetic caches and tiny configs."""

import numpy as np
import pytest
import torch

from hodor_schemas import spec_from_cache
from hodor_testing.synthetic_cache import make_synthetic_cache
from hodor_train.config import InputsConfig, TrainConfig, policy_config_for_cache
from hodor_train.data import open_training_cache

torch.set_num_threads(1)

TINY = {"width": 32, "heads": 2, "head_hidden": (32,), "horizon": 1, "temporal_ensemble": False}
"""A policy small enough for tests that train, single-step unless a test asks for chunks."""


@pytest.fixture(scope="session")
def small_cache(tmp_path_factory):
    """Two cameras, six unequal episodes, 7-d state and action, a 2x2 dense grid, some invalid slots."""
    return make_synthetic_cache(tmp_path_factory.mktemp("cache") / "small.zarr", lengths=(12, 9, 15, 7, 11, 10), dense_grid=(2, 2))


@pytest.fixture(scope="session")
def box_cache(tmp_path_factory):
    """Ten episodes whose actions are a function of object 0's box, which the scene feature does not carry."""
    return make_synthetic_cache(tmp_path_factory.mktemp("cache") / "box.zarr")


def _configs(cache, out, levels="scene,objects,parts", policy=None, **train):
    """(TrainConfig, PolicyConfig) for a tiny run on `cache`."""
    spec = spec_from_cache(open_training_cache(cache))
    settings = {**TINY, **(policy or {})}
    inputs = {name: settings.pop(name) for name in list(settings) if name in InputsConfig.__dataclass_fields__}
    policy_cfg = policy_config_for_cache(spec, InputsConfig(levels=levels, **inputs), **settings)
    train_cfg = TrainConfig(cache=str(cache), out=str(out), **{"steps": 20, "batch_size": 16, "log_every": 5, "val_every": 10, "save_every": 10, **train})
    return train_cfg, policy_cfg


def _random_batch(policy_cfg, B=4, seed=0, parts_per_object=3):
    """A batch of B random frames for `policy_cfg`, shaped as the cache stores them (P = K x parts_per_object)."""
    rng = np.random.default_rng(seed)
    K = policy_cfg.num_objects
    P = K * parts_per_object
    trees = {}
    for cam in policy_cfg.cameras:
        part_valid = rng.random((B, P)) < 0.6
        fields = {
            "scene_feature": rng.normal(size=(B, cam.scene_dim)).astype(np.float16),
            "scene_box": np.tile(np.array([0, 0, 1, 1], np.float32), (B, 1)),
            "object_feature": rng.normal(size=(B, K, cam.slot_dim)).astype(np.float16),
            "object_box": rng.random((B, K, 4)).astype(np.float32),
            "object_valid": rng.random((B, K)) < 0.7,
            "part_feature": rng.normal(size=(B, P, cam.slot_dim)).astype(np.float16),
            "part_box": rng.random((B, P, 4)).astype(np.float32),
            "part_valid": part_valid,
            "part_parent": np.where(part_valid, np.repeat(np.arange(K), parts_per_object)[None], -1).astype(np.int16),
        }
        if cam.dense_grid:
            fields["dense_feature"] = rng.normal(size=(B, *cam.dense_grid, cam.slot_dim)).astype(np.float16)
        trees[cam.key] = {k: torch.from_numpy(v) for k, v in fields.items()}
    H, A = policy_cfg.horizon, policy_cfg.action_dim
    return {
        "trees": trees,
        "state": torch.from_numpy(rng.normal(size=(B, max(policy_cfg.state_dim, 1))).astype(np.float32)[:, : policy_cfg.state_dim]),
        "action": torch.from_numpy(rng.normal(size=(B, H, A)).astype(np.float32)),
        "action_is_pad": torch.zeros(B, H, dtype=torch.bool),
    }


@pytest.fixture
def configs():
    """configs(cache, out, levels=..., policy={...}, **train) -> (TrainConfig, PolicyConfig) of a tiny run."""
    return _configs


@pytest.fixture
def random_batch():
    """random_batch(policy_cfg, B=4, seed=0) -> a batch of random frames shaped as the cache stores them."""
    return _random_batch
