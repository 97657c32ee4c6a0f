"""`hodor diagnose localisation`: held-out regression of the privileged offset from each representation's inputs."""

import json

import numpy as np
import pytest
import zarr

from hodor_cli.app import HODOR_ERROR_EXIT
from hodor_schemas import HodorError
from hodor_schemas.integrity import WRITE_EVERY_CHUNK
from hodor_testing.synthetic_cache import make_synthetic_cache
from hodor_schemas.slots import field_path
from hodor_bench.localisation import diagnose_localisation, held_out_predictions

TOP = "observation.images.top"


@pytest.fixture(scope="module")
def boxed_cache(tmp_path_factory):
    """A synthetic cache whose privileged state is a tenth of object 0's box centre in the top camera: object
    boxes carry it exactly (each camera sees the centre through an affine map), features and scene do not."""
    path = make_synthetic_cache(tmp_path_factory.mktemp("loc") / "c.zarr")
    root = zarr.open_group(str(path), mode="r+")
    box = root[field_path(TOP, "object_box")][:][:, 0]  # (T, 4)
    target = 0.1 * np.stack([box[:, 0] + box[:, 2], box[:, 1] + box[:, 3]], 1) / 2  # (T, 2)
    del root["frames/privileged"]
    root.create_array("frames/privileged", data=target.astype(np.float32))
    return path, target


def test_boxes_locate_what_they_carry_and_features_that_carry_nothing_do_not(boxed_cache):
    path, _ = boxed_cache
    report = diagnose_localisation(str(path), ("object-boxes", "scene-only"), objects=("eggplant",))
    boxes, scene = report.representations["object-boxes"]["error_cm"], report.representations["scene-only"]["error_cm"]
    assert set(boxes) == {TOP, "observation.images.wrist"}
    assert boxes[TOP] < 0.05 * report.mean_guess_cm and boxes["observation.images.wrist"] < 0.05 * report.mean_guess_cm
    # The scene feature carries no position: the probe does no better than the training episodes' mean.
    assert scene[TOP] > 0.8 * report.mean_guess_cm
    assert report.episodes == 10 and report.frames == sum((40, 31, 52, 27, 45, 36, 48, 33, 42, 29))


def test_no_episode_is_predicted_by_a_probe_that_saw_it():
    # Each episode's target is its own random constant and its inputs a random code of the episode: a probe
    # that saw the episode would predict it, one that did not can only guess.
    rng = np.random.default_rng(0)
    episodes = np.repeat(np.arange(20), 30)
    codes, targets = rng.normal(size=(20, 40)), rng.uniform(-0.1, 0.1, size=(20, 2))
    x, y = codes[episodes] + 0.01 * rng.normal(size=(600, 40)), targets[episodes]
    predictions, _ = held_out_predictions(x, y, episodes)
    blind = np.linalg.norm(y - y.mean(0), axis=1).mean()
    assert np.linalg.norm(predictions - y, axis=1).mean() > 0.7 * blind


def test_the_command_writes_error_cm_per_representation_and_camera(boxed_cache, cli, tmp_path):
    path, _ = boxed_cache
    code, stdout, err = cli("diagnose", "localisation", "--cache", path, "--representations", "object-boxes,hodor",
                            "--objects", "eggplant", "--out", tmp_path / "report.json")
    assert code == 0, err
    report = json.loads((tmp_path / "report.json").read_text())
    assert set(report["representations"]) == {"object-boxes", "hodor"}
    assert set(report["representations"]["hodor"]["error_cm"]) == {TOP, "observation.images.wrist"}
    assert "object-boxes" in stdout


def test_a_cache_without_privileged_state_or_with_too_few_episodes_is_refused(tmp_path, cli):
    plain = make_synthetic_cache(tmp_path / "plain.zarr", lengths=(3,) * 10)
    code, _, err = cli("diagnose", "localisation", "--cache", plain)
    assert code == HODOR_ERROR_EXIT and "holds no privileged state" in err and len(err.strip().splitlines()) == 1
    few = make_synthetic_cache(tmp_path / "few.zarr", lengths=(3,) * 4)
    root = zarr.open_group(str(few), mode="r+")
    del root["frames/privileged"]
    # Written as precompute writes (every chunk stored, zeros too), so the cache is not refused as damaged.
    root.create_array("frames/privileged", data=np.zeros((12, 2), np.float32), config=WRITE_EVERY_CHUNK)
    with pytest.raises(HodorError, match="needs at least 10"):
        diagnose_localisation(str(few))
    with pytest.raises(HodorError, match="unknown representation 'dense'"):
        diagnose_localisation(str(few), ("dense",))
