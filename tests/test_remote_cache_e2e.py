"""A cache on an S3 store (moto's server) end to end: `hodor precompute --out s3://...` cut off mid-episode and
resumed gives the cache a local run gives, a rerun skips every episode, `hodor inspect-cache` reads it, and
`hodor train --cache s3://...` (streamed, through a reader process) trains as it does from a local copy."""

import json
import math

import numpy as np
import pytest
import zarr

from hodor_testing.toy_dataset import ToyDatasetConfig, write_toy_dataset
from hodor_schemas import locate, open_cache

ARGS = ["--preset", "tiny-random", "--objects", "red block,blue bowl"]
TINY = ["--width", "32", "--heads", "2", "--hidden", "32", "--batch-size", "8", "--steps", "4", "--log-every", "1",
        "--val-every", "4", "--save-every", "4", "--seed", "3", "--device", "cpu", "--no-progress"]


def arrays(cache) -> dict[str, np.ndarray]:
    root = zarr.open_group(locate(cache).store(read_only=True), mode="r")
    found = {}

    def walk(group, prefix):
        for name, arr in group.arrays():
            found[prefix + name] = arr[...]
        for name, sub in group.groups():
            walk(sub, f"{prefix}{name}/")

    walk(root, "")
    return found


@pytest.mark.slow
def test_precompute_resume_and_train_on_s3(s3_bucket, tmp_path, cli, monkeypatch):
    from hodor_pre.encoder import SlotTreeEncoder

    dataset = write_toy_dataset(tmp_path / "ds", ToyDatasetConfig(episode_lengths=(6, 4, 5), image_size=48))
    local, remote = tmp_path / "local.zarr", f"{s3_bucket}/caches/cache.zarr"
    code, _, err = cli("precompute", "--dataset", dataset, "--out", local, *ARGS)
    assert code == 0, err

    encode, calls = SlotTreeEncoder.encode_episode, []

    def fail_in_the_second_episode(self, frames, *args, **kwargs):
        calls.append(len(frames))
        if len(calls) == 3:  # two cameras per episode: the second episode's second camera
            raise RuntimeError("connection reset")
        return encode(self, frames, *args, **kwargs)

    with monkeypatch.context() as patch:
        patch.setattr(SlotTreeEncoder, "encode_episode", fail_in_the_second_episode)
        code, _, _ = cli("precompute", "--dataset", dataset, "--out", remote, *ARGS)
    assert code != 0 and open_cache(remote, require_complete=False)["episodes/done"][:].tolist() == [True, False, False]
    code, out, err = cli("precompute", "--dataset", dataset, "--out", remote, *ARGS)
    assert code == 0 and "1 already done" in out, err
    clean, resumed = arrays(local), arrays(remote)
    assert clean.keys() == resumed.keys()
    for name in clean:
        np.testing.assert_array_equal(resumed[name], clean[name], err_msg=name)
    assert open_cache(remote).attrs["packed"] is True
    code, out, err = cli("precompute", "--dataset", dataset, "--out", remote, *ARGS)
    assert code == 0 and "3 already done" in out, err
    code, out, err = cli("inspect-cache", remote, "--json")
    assert code == 0 and json.loads(out)["cache"] == remote, err

    # The same cache brought to local disk trains the same policy as the cache streamed from the store.
    copy = tmp_path / "copy.zarr"
    place = locate(remote)
    place.fs.get(place.path, str(copy), recursive=True)
    code, _, err = cli("train", "--cache", remote, "--out", tmp_path / "run-s3", "--load", "stream", "--read-workers", "1", *TINY)
    assert code == 0, err
    code, _, err = cli("train", "--cache", copy, "--out", tmp_path / "run-local", "--load", "memory", "--read-workers", "0", *TINY)
    assert code == 0, err
    rows = {name: [json.loads(line) for line in (tmp_path / name / "metrics.jsonl").read_text().splitlines()]
            for name in ("run-s3", "run-local")}
    losses = {name: [r["loss"] for r in run if "loss" in r] for name, run in rows.items()}
    assert len(losses["run-s3"]) == 4 and all(math.isfinite(x) for x in losses["run-s3"])
    np.testing.assert_allclose(losses["run-s3"], losses["run-local"], rtol=1e-5)
    val = {name: [r["val_loss"] for r in run if "val_loss" in r] for name, run in rows.items()}
    np.testing.assert_allclose(val["run-s3"], val["run-local"], rtol=1e-5)
    config = json.loads((tmp_path / "run-s3" / "config.json").read_text())
    assert config["cache"]["path"] == remote
