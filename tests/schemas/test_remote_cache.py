"""Caches on object storage (hodor_schemas.storage): paths and URLs located alike, a cache packed on an S3 store
(moto's server) equal to one packed on local disk, and every way a URL can be wrong as a one-line error."""

import numpy as np
import pytest
import zarr

from hodor_cli.app import HODOR_ERROR_EXIT
from hodor_schemas import CacheError, HodorError, locate, open_cache, pack_cache
from hodor_testing.synthetic_cache import make_synthetic_cache


def test_paths_and_urls_are_located_alike(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for given in ("c.zarr", str(tmp_path / "c.zarr"), f"file://{tmp_path}/c.zarr"):
        place = locate(given)
        assert place.is_local and place.path == str(tmp_path / "c.zarr") and place.absolute == str((tmp_path / "c.zarr").resolve())
        assert str(place) == given and place.name == "c.zarr"
    place = locate("s3://bucket/prefix/c.zarr")
    assert not place.is_local and place.path == "bucket/prefix/c.zarr" and place.bucket == "bucket"
    assert place.absolute == "s3://bucket/prefix/c.zarr" and place.join("frames", "action").path == "bucket/prefix/c.zarr/frames/action"
    assert locate(place) is place


@pytest.fixture(scope="module")
def unpacked(tmp_path_factory):
    # One camera and few frames: every chunk is an object to copy to the server and back.
    return make_synthetic_cache(tmp_path_factory.mktemp("remote") / "c.zarr", lengths=(4, 3, 5), cameras=("observation.images.top",),
                                dense_grid=(2, 2))


def _tree(cache):
    """Every array of a cache with its values, dtype and chunks, and the root attributes."""
    root = zarr.open_group(locate(cache).store(read_only=True), mode="r")
    arrays = {}

    def walk(group, prefix):
        for name, arr in group.arrays():
            arrays[prefix + name] = (arr[...], arr.dtype, arr.chunks)
        for name, sub in group.groups():
            walk(sub, f"{prefix}{name}/")

    walk(root, "")
    return arrays, dict(root.attrs)


def test_packing_on_s3_equals_packing_on_local_disk(unpacked, s3_bucket, tmp_path):
    import shutil

    local = tmp_path / "c.zarr"
    shutil.copytree(unpacked, local)
    remote = locate(f"{s3_bucket}/caches/c.zarr")
    remote.fs.put(str(unpacked), remote.path, recursive=True)
    pack_cache(local)
    pack_cache(remote.url)
    (a, a_attrs), (b, b_attrs) = _tree(local), _tree(remote)
    assert a.keys() == b.keys() and a_attrs == b_attrs and a_attrs["packed"] is True
    for key, (values, dtype, chunks) in a.items():
        np.testing.assert_array_equal(b[key][0], values, err_msg=key)
        assert b[key][1:] == (dtype, chunks), key
    assert a["cameras/observation.images.top/dense/feature"][2][0] > 1  # the optional level is packed too
    assert open_cache(remote.url).attrs["packed"] is True


def _one_line(exc_info, *needles):
    message = str(exc_info.value)
    assert "\n" not in message, message
    for needle in needles:
        assert needle in message, message


def test_a_command_on_s3_ends_without_unclosed_sessions(unpacked, s3_bucket):
    # zarr's first reads are concurrent: without one client opened before them, each makes its own S3 client,
    # and every client left open is an "Unclosed client session" warning when the process ends.
    import subprocess
    import sys
    from pathlib import Path

    remote = locate(f"{s3_bucket}/warnings/c.zarr")
    remote.fs.put(str(unpacked), remote.path, recursive=True)
    pack_cache(remote.url)
    result = subprocess.run([str(Path(sys.executable).with_name("hodor")), "inspect-cache", remote.url],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "observation.images.top" in result.stdout
    assert "Unclosed" not in result.stderr, result.stderr


def test_a_missing_cache_or_bucket_names_the_fix(s3_bucket):
    with pytest.raises(CacheError) as missing:
        open_cache(f"{s3_bucket}/none.zarr")
    _one_line(missing, f"cache {s3_bucket}/none.zarr does not exist", "hodor precompute")
    with pytest.raises(HodorError) as bucket:
        open_cache("s3://no-such-bucket/c.zarr")
    _one_line(bucket, "bucket 'no-such-bucket' of s3://no-such-bucket/c.zarr does not exist", "create it")


def _one_error_line(result, needle):
    code, _, err = result
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert code == HODOR_ERROR_EXIT and len(errors) == 1 and "Traceback" not in err, err
    assert needle in errors[0], errors[0]


def test_cli_commands_refuse_a_missing_bucket_in_one_line(s3_bucket, tmp_path, cli, toy_dataset, monkeypatch):
    monkeypatch.chdir(tmp_path)  # where a URL taken for a local path would be written
    missing = "s3://no-such-bucket/c.zarr"
    _one_error_line(cli("train", "--cache", missing, "--out", tmp_path / "run", "--no-progress"), "bucket 'no-such-bucket'")
    _one_error_line(cli("inspect-cache", missing), "bucket 'no-such-bucket'")
    _one_error_line(cli("precompute", "--dataset", toy_dataset, "--out", missing, "--preset", "tiny-random", "--objects", "red block",
                        "--episodes", "1"), "bucket 'no-such-bucket'")
    assert not list(tmp_path.iterdir())


def test_no_credentials_names_the_variables(s3_bucket, monkeypatch, tmp_path):
    import s3fs

    for name in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY"):
        monkeypatch.delenv(name)
    # No other source of credentials: no files, no instance metadata service to wait for.
    monkeypatch.setenv("AWS_SHARED_CREDENTIALS_FILE", str(tmp_path / "none"))
    monkeypatch.setenv("AWS_CONFIG_FILE", str(tmp_path / "none"))
    monkeypatch.setenv("AWS_EC2_METADATA_DISABLED", "true")
    s3fs.S3FileSystem.clear_instance_cache()
    with pytest.raises(HodorError) as refused:
        open_cache(f"{s3_bucket}/c.zarr")
    _one_line(refused, f"cannot reach {s3_bucket}/c.zarr", "NoCredentialsError", "AWS_ACCESS_KEY_ID")


@pytest.mark.parametrize("url, needle", [
    ("nosuch://bucket/c.zarr", "Protocol not known: nosuch"),
    ("s3://", "names no bucket"),
])
def test_a_url_fsspec_cannot_use_is_refused(url, needle):
    with pytest.raises(HodorError) as refused:
        open_cache(url)
    _one_line(refused, needle)


def test_a_hub_url_is_held_by_its_repository(monkeypatch):
    """hf:// (huggingface_hub's filesystem) names a repository, not a bucket: that is what is checked first."""
    import huggingface_hub.constants

    place = locate("hf://datasets/user/kitchen/caches/c.zarr")
    assert place.bucket == "datasets/user/kitchen" and place.path == "datasets/user/kitchen/caches/c.zarr"
    assert locate("hf://user/model/c.zarr").bucket == "user/model"
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)  # the hub is not reached from here
    with pytest.raises(HodorError, match=r"^cannot reach hf://datasets/user/kitchen/caches/c.zarr \(.*\): .*HF_TOKEN"):
        place.exists()
