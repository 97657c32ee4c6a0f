"""Packing a finished cache: same values, larger chunks, and an interrupted packing finished by a rerun."""

import shutil

import numpy as np
import pytest
import zarr

from hodor_schemas import open_cache, pack_cache
from hodor_schemas.packing import PACKING, UNPACKED, _pack_array, frames_per_chunk
from hodor_schemas.synthetic import make_synthetic_cache


def _camera_arrays(path):
    root = zarr.open_group(str(path), mode="r")
    out = {}
    for cam in root.attrs["cameras"]:
        for level, group in root[f"cameras/{cam}"].groups():
            for name, arr in group.arrays():
                out[f"{cam}/{level}/{name}"] = arr
    return out


@pytest.fixture(scope="module")
def unpacked(tmp_path_factory):
    return make_synthetic_cache(tmp_path_factory.mktemp("pack") / "c.zarr", lengths=(30, 25, 41))


def test_frames_per_chunk():
    assert frames_per_chunk(1 << 20) == 1 and frames_per_chunk(1000) == 1024 and frames_per_chunk(1) == 4096
    assert frames_per_chunk(3000) == 256  # a power of two near 1 MiB


def test_packing_keeps_values_and_grows_chunks(unpacked, tmp_path):
    copy = tmp_path / "c.zarr"
    shutil.copytree(unpacked, copy)
    before = {k: a[...] for k, a in _camera_arrays(copy).items()}
    assert all(a.chunks[0] == 1 for a in _camera_arrays(copy).values())
    pack_cache(copy)
    after = _camera_arrays(copy)
    assert after.keys() == before.keys()
    for key, arr in after.items():
        np.testing.assert_array_equal(arr[...], before[key], err_msg=key)
        assert arr.chunks[0] > 1, key
    assert open_cache(copy).attrs["packed"] is True
    assert not [p for p in copy.rglob("*") if p.name.endswith((PACKING, UNPACKED))]


@pytest.mark.parametrize("stage", ["copying", "after-first-rename", "after-second-rename"])
def test_interrupted_packing_is_finished_by_a_rerun(unpacked, tmp_path, stage):
    copy = tmp_path / "c.zarr"
    shutil.copytree(unpacked, copy)
    before = {k: a[...] for k, a in _camera_arrays(copy).items()}
    cam = zarr.open_group(str(copy), mode="r").attrs["cameras"][0]
    target = copy / "cameras" / cam / "objects" / "feature"
    # Pack one array in a scratch copy to get a complete replacement, then stage the interruption.
    scratch = tmp_path / "scratch.zarr"
    shutil.copytree(unpacked, scratch)
    _pack_array(scratch / "cameras" / cam / "objects" / "feature")
    packed_copy = scratch / "cameras" / cam / "objects" / "feature"
    tmp, old = target.with_name("feature" + PACKING), target.with_name("feature" + UNPACKED)
    if stage == "copying":
        shutil.copytree(packed_copy, tmp)
        zarr.open_array(str(tmp), mode="r+").attrs["complete"] = False  # an unfinished copy
    elif stage == "after-first-rename":
        shutil.copytree(packed_copy, tmp)
        target.rename(old)
    else:
        target.rename(old)
        shutil.copytree(packed_copy, target)
    pack_cache(copy)
    for key, arr in _camera_arrays(copy).items():
        np.testing.assert_array_equal(arr[...], before[key], err_msg=key)
        assert arr.chunks[0] > 1
    assert not [p for p in copy.rglob("*") if p.name.endswith((PACKING, UNPACKED))]
