"""The encoder's output pinned: `hodor precompute` on a stored dataset gives, array by array, the stored cache.

Any change that moves a feature, a box, a mask or a slot's validity fails here, whatever it was meant to do. When
a change moves them on purpose, regenerate the golden arrays and say why in the commit:

    .venv/bin/python tests/pre/test_golden.py [NAME ...]   (default: every one of COMMANDS)

Inputs, stored so that they are the same whatever recorder or simulator this code has:
- `tests/data/legacy_v1/dataset`: a two-episode toy LeRobot dataset (4 + 3 frames, 40 px), for tiny-random;
- `tests/data/kitchen/light-switch`: one kitchen demonstration, for offline (the simulator's masks and frames
  rendered from its stored states, MobileNetV2's ImageNet weights), made by
  `hodor sim record --task "light switch" --episodes 1 --seed 7 --image-size 64 --out tests/data/kitchen/light-switch`.
Output: `tests/data/golden/<name>.npz`, every array of the cache, packed.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
import zarr

DATA = Path(__file__).parent.parent / "data"
GOLDEN = DATA / "golden"
COMMANDS = {
    "tiny-random": (DATA / "legacy_v1" / "dataset",
                    ["--preset", "tiny-random", "--cameras", "observation.images.top", "--mask-size", "8", "--seed", "0"]),
    "offline": (DATA / "kitchen" / "light-switch", ["--preset", "offline", "--input-size", "112", "--mask-size", "8"]),
}
"""The dataset and precompute settings of each golden cache."""
MASK_TOLERANCE = 0.01
"""Share of mask pixels that may differ: a mask is a threshold of model outputs, where another CPU's last bit can
flip a pixel on the edge."""
BOX_TOLERANCE = 1 / 40
"""A box may move by the pixel such a flip adds or removes (the dataset's frames are 40 px)."""
FEATURE_TOLERANCE = 4e-3
"""Absolute, on float16 features of magnitude up to about 2.5 (a float16 step there is 0.002): another CPU's
kernels may round the last bit differently; a change of the encoder moves them further (a 5 % change of the pooled
features fails)."""


def cache_arrays(path: Path) -> dict[str, np.ndarray]:
    root = zarr.open_group(str(path), mode="r")
    return {name: a[...] for name, a in root.members(max_depth=None) if isinstance(a, zarr.Array)}


def precompute(name: str, out: Path) -> Path:
    from hodor_cli.app import main

    argv = sys.argv
    dataset, settings = COMMANDS[name]
    sys.argv = ["hodor", "precompute", "--dataset", str(dataset), "--out", str(out), *settings]
    try:
        main()
    except SystemExit as exc:
        assert not exc.code, f"precompute exited {exc.code}"
    finally:
        sys.argv = argv
    return out


@pytest.mark.parametrize("name", ["tiny-random", pytest.param("offline", marks=pytest.mark.slow)])  # offline renders 42 frames
def test_precompute_gives_the_golden_cache(name, tmp_path):
    made = cache_arrays(precompute(name, tmp_path / "cache.zarr"))
    with np.load(GOLDEN / f"{name}.npz") as stored:
        golden = dict(stored)
    assert made.keys() == golden.keys()
    for key, want in golden.items():
        if np.issubdtype(want.dtype, np.floating):
            tolerance = BOX_TOLERANCE if key.endswith("/box") else FEATURE_TOLERANCE
            np.testing.assert_allclose(made[key].astype(np.float32), want.astype(np.float32), atol=tolerance, rtol=0, err_msg=key)
        elif key.endswith("/mask"):
            assert made[key].shape == want.shape, key
            assert (made[key] != want).mean() <= MASK_TOLERANCE, key
        else:
            np.testing.assert_array_equal(made[key], want, err_msg=key)


if __name__ == "__main__":
    import tempfile

    GOLDEN.mkdir(exist_ok=True)
    for name in sys.argv[1:] or COMMANDS:
        with tempfile.TemporaryDirectory() as folder:
            np.savez_compressed(GOLDEN / f"{name}.npz", **cache_arrays(precompute(name, Path(folder) / "cache.zarr")))
        print(f"wrote {GOLDEN / name}.npz")
