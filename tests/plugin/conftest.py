"""Fixtures of the LeRobot plugin's tests: a toy LeRobot dataset with two cameras of different sizes (a video
and an image camera) and a 7-d action, its tiny-random cache, the plugin's policy built as lerobot-train builds
it, and `lerobot-train` run as a subprocess."""

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

TINY = {"width": 32, "heads": 2, "head_hidden": (32,)}
"""A policy small enough for tests that train."""
PRECOMPUTE = ["--preset", "tiny-random", "--objects", "red block,blue bowl", "--input-size", "56"]
LEROBOT_TRAIN = str(Path(sys.executable).with_name("lerobot-train"))


@dataclass(frozen=True)
class Toy:
    dataset: Path
    """LeRobot dataset root: episodes of 4 and 3 frames, a 40 px video camera and a 32 px image camera."""
    cache: Path
    """Its tiny-random slot-tree cache."""
    repo_id: str = "hodor/toy"
    """The repo id write_toy_dataset gives its datasets."""
    precompute: tuple[str, ...] = tuple(PRECOMPUTE)
    """`hodor precompute`'s settings of its cache, for caches of other datasets made the same way."""

    def train_args(self, out: Path, *extra: str) -> list[str]:
        """lerobot-train's arguments for a 20-step tiny run into `out`."""
        tiny = [f"--policy.{k}={list(v) if isinstance(v, tuple) else v}" for k, v in TINY.items()]
        return [
            "--policy.type=hodor", f"--policy.cache={self.cache}", f"--dataset.repo_id={self.repo_id}", f"--dataset.root={self.dataset}",
            "--steps", "20", "--batch_size", "4", "--output_dir", str(out), "--policy.device=cpu", "--num_workers=0", *tiny, *extra,
        ]


@pytest.fixture(scope="session")
def toy(tmp_path_factory, cli) -> Toy:
    from hodor_testing.toy_dataset import ToyDatasetConfig, write_toy_dataset

    folder = tmp_path_factory.mktemp("plugin")
    dataset = write_toy_dataset(folder / "ds", ToyDatasetConfig(episode_lengths=(4, 3), image_size=40, image_camera_size=32))
    code, _, err = cli("precompute", "--dataset", dataset, "--out", folder / "cache.zarr", *Toy.precompute)
    assert code == 0, err
    return Toy(dataset, folder / "cache.zarr")


def _make_policy(dataset, cache: Path | None, **settings):
    import lerobot_policy_hodor
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    config = lerobot_policy_hodor.HodorConfig(cache=cache and str(cache), device="cpu", **{**TINY, **settings})
    meta = dataset if isinstance(dataset, LeRobotDatasetMetadata) else LeRobotDatasetMetadata(Toy.repo_id, root=dataset)
    return make_policy(config, ds_meta=meta)


@pytest.fixture
def plugin_policy():
    """plugin_policy(dataset, cache, **settings): the plugin's tiny policy, built as lerobot-train builds it
    (lerobot's make_policy with the dataset's metadata); dataset: its root, or its LeRobotDatasetMetadata."""
    return _make_policy


def _lerobot_train(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([LEROBOT_TRAIN, *args], capture_output=True, text=True, env=env, timeout=600)


@pytest.fixture(scope="session")
def lerobot_train():
    """lerobot_train(*args): run `lerobot-train ARGS` (with the project's Accelerate, as a user runs it)."""
    return _lerobot_train


@pytest.fixture(scope="session")
def trained(toy, lerobot_train, tmp_path_factory) -> Path:
    """The output folder of a 20-step lerobot-train run on `toy`."""
    out = tmp_path_factory.mktemp("lerobot") / "run"
    result = lerobot_train(*toy.train_args(out))
    assert result.returncode == 0, result.stderr[-3000:]
    return out
