"""Packing a finished cache: same values, larger chunks, and a packing killed at any point finished by a rerun,
on local disk and on an S3 store (moto's server), where a move is a copy followed by a deletion."""

import shutil

import numpy as np
import pytest
import zarr

from hodor_schemas import locate, open_cache, pack_cache
from hodor_schemas import packing
from hodor_schemas.packing import PACKING, _pack_array, frames_per_chunk
from hodor_schemas.slots import array_path
from hodor_testing.synthetic_cache import make_synthetic_cache


def camera_arrays(cache):
    """Every per-camera array of a cache (a path, URL or Location), by cameras/<camera>/<level>/<name>."""
    root = zarr.open_group(locate(cache).store(read_only=True), mode="r")
    out = {}
    for cam in root.attrs["cameras"]:
        for level, group in root[f"cameras/{cam}"].groups():
            for name, arr in group.arrays():
                out[f"{cam}/{level}/{name}"] = arr
    return out


def leftovers(cache):
    """Objects of a packing's copies left in a cache."""
    cache = locate(cache)
    return [p for p in cache.fs.find(cache.path) if PACKING in p]


@pytest.fixture(scope="module")
def unpacked(tmp_path_factory):
    return make_synthetic_cache(tmp_path_factory.mktemp("pack") / "c.zarr", lengths=(30, 25, 41))


@pytest.fixture(scope="module")
def small_unpacked(tmp_path_factory):
    """One camera, 15 frames: few objects, so that copying it to the S3 server is quick."""
    return make_synthetic_cache(tmp_path_factory.mktemp("pack") / "small.zarr", lengths=(5, 4, 6), cameras=("observation.images.top",))


@pytest.fixture(params=["local", pytest.param("s3", marks=pytest.mark.slow)])
def place(request, tmp_path):
    """Where a test's caches go: a local folder or a bucket on the S3 server (some hundred requests per test, slow
    on a loaded machine)."""
    return locate(tmp_path if request.param == "local" else request.getfixturevalue("s3_bucket"))


def copy_to(cache, place, name="c.zarr"):
    """A copy of the local cache `cache` at `place`/`name`."""
    target = place.join(name)
    target.fs.put(str(cache), target.path, recursive=True)
    return target


def test_frames_per_chunk():
    assert frames_per_chunk(1 << 20) == 1 and frames_per_chunk(1000) == 1024 and frames_per_chunk(1) == 4096
    assert frames_per_chunk(3000) == 256  # a power of two near 1 MiB


def test_packing_keeps_values_and_grows_chunks(unpacked, tmp_path):
    copy = tmp_path / "c.zarr"
    shutil.copytree(unpacked, copy)
    before = {k: a[...] for k, a in camera_arrays(copy).items()}
    assert all(a.chunks[0] == 1 for a in camera_arrays(copy).values())
    pack_cache(copy)
    after = camera_arrays(copy)
    assert after.keys() == before.keys()
    for key, arr in after.items():
        np.testing.assert_array_equal(arr[...], before[key], err_msg=key)
        assert arr.chunks[0] > 1, key
    assert open_cache(copy).attrs["packed"] is True
    assert not leftovers(copy)


def _stage(cache, array, stage, monkeypatch):
    """Leave `array` of `cache` as a packing killed at `stage` would."""
    fs = cache.fs
    copy = array.suffixed(PACKING)

    def killed(*args):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:  # a whole copy beside the intact original
        patch.setattr(packing, "_replace", killed)
        with pytest.raises(KeyboardInterrupt):
            _pack_array(array)
    objects = sorted(fs.find(copy.path))
    chunks = [p for p in objects if not p.endswith("zarr.json")]
    if stage == "copying":  # killed before the copy was complete
        del zarr.open_array(copy.store(), mode="r+").attrs["complete"]
        fs.rm(chunks[: max(1, len(chunks) // 2)])
    elif stage == "removing-original":  # the original partly deleted, its zarr.json first
        original = sorted(fs.find(array.path), key=lambda p: not p.endswith("zarr.json"))
        fs.rm(original[: len(original) // 2])
    elif stage == "moving":  # the original gone, part of the copy's objects copied into its place
        array.remove()
        for p in objects[: len(objects) // 2]:
            target = array.path + p[len(copy.path):]
            fs.makedirs(fs._parent(target), exist_ok=True)
            fs.cp_file(p, target)
    elif stage in ("removing-copy", "removing-copy-metadata"):  # the move copied everything and had begun deleting the copy
        array.remove()
        fs.copy(copy.path, array.path, recursive=True)
        fs.rm(chunks[:1] if stage == "removing-copy" else [copy.path + "/zarr.json"])
    else:
        assert stage == "copied"


@pytest.mark.parametrize("stage", ["copying", "copied", "removing-original", "moving", "removing-copy", "removing-copy-metadata"])
def test_interrupted_packing_is_finished_by_a_rerun(small_unpacked, place, stage, monkeypatch):
    cache = copy_to(small_unpacked, place)
    before = {k: a[...] for k, a in camera_arrays(cache).items()}
    cam = open_cache(cache).attrs["cameras"][0]
    _stage(cache, cache.join(array_path(cam, "objects", "feature")), stage, monkeypatch)
    pack_cache(cache)
    after = camera_arrays(cache)
    assert after.keys() == before.keys()
    for key, arr in after.items():
        np.testing.assert_array_equal(arr[...], before[key], err_msg=key)
        assert arr.chunks[0] > 1, key
    assert not leftovers(cache)
