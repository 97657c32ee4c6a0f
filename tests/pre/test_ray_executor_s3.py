"""The Ray executor starting a Ray of its own (none runs in this process) and writing a cache on an S3 store (moto's
server): the workers open the cache by its URL, and the cache equals the local executor's on local disk. A module of
its own, since test_ray_executor.py keeps a Ray running for all of its tests."""

import numpy as np
import pytest
import zarr

from hodor_pre.precompute_config import ExecutorConfig, resolve_config
from hodor_pre.precompute import run_precompute
from hodor_testing.toy_dataset import ToyDatasetConfig, write_toy_dataset
from hodor_schemas import locate

WRIST = "observation.images.wrist"


def precompute(dataset, out, executor: ExecutorConfig):
    cfg = resolve_config("tiny-random", {"objects": "red block,blue bowl"})
    return run_precompute(str(dataset), out, cfg, cameras=[WRIST], echo=lambda *_: None, executor=executor)


def _arrays(cache) -> dict[str, np.ndarray]:
    members = zarr.open_group(locate(cache).store(read_only=True), mode="r").members(max_depth=None)
    return {name: member[...] for name, member in members if isinstance(member, zarr.Array)}


@pytest.mark.slow
def test_ray_started_here_writes_the_local_cache_to_s3(s3_bucket, tmp_path):
    ray = pytest.importorskip("ray")
    assert not ray.is_initialized()
    dataset = write_toy_dataset(tmp_path / "ds", ToyDatasetConfig(episode_lengths=(4, 3), image_size=32))
    local, remote = tmp_path / "local.zarr", f"{s3_bucket}/caches/cache.zarr"
    precompute(dataset, local, ExecutorConfig())
    # Started by the run after the bucket's credentials and endpoint are set, so that its workers inherit them.
    summary = precompute(dataset, remote, ExecutorConfig("ray", workers=2))
    assert (summary.episodes_done, summary.frames) == (2, 7)
    assert not ray.is_initialized()  # the Ray the run started is shut down with it
    expected, actual = _arrays(local), _arrays(remote)
    assert expected.keys() == actual.keys()
    for name in expected:
        np.testing.assert_array_equal(actual[name], expected[name], err_msg=name)
