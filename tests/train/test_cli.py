"""`hodor train` on the command line: a run, its resume, and one-line errors for bad input."""

import json

import pytest
import zarr

from hodor_cli import train_cmd  # noqa: F401  (registers the train command)
from hodor_cli.base import app
from hodor_schemas import HodorError
from hodor_testing.synthetic_cache import make_synthetic_cache

TINY = ["--width", "32", "--heads", "2", "--hidden", "32", "--batch-size", "16", "--no-progress"]


def hodor(*args):
    app([str(a) for a in args], standalone_mode=False)


def one_line_error(*args) -> str:
    with pytest.raises(HodorError) as err:
        hodor(*args)
    assert "\n" not in str(err.value)
    return str(err.value)


def test_train_then_resume_from_the_command_line(small_cache, tmp_path):
    run = tmp_path / "run"
    hodor("train", "--cache", small_cache, "--out", run, "--steps", 8, "--seed", 0, "--levels", "scene,objects", *TINY)
    assert (run / "checkpoints" / "last" / "model.safetensors").is_file() and (run / "checkpoints" / "last" / "config.json").is_file()
    assert "already exists" in one_line_error("train", "--cache", small_cache, "--out", run, "--steps", 8)
    assert "--lr cannot change" in one_line_error("train", "--out", run, "--steps", 12, "--lr", "0.1", "--resume")
    hodor("train", "--cache", small_cache, "--out", run, "--steps", 12, "--resume-every", 2, "--resume", "--no-progress")
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["step"] == 12
    config = json.loads((run / "config.json").read_text())
    assert config["train"]["steps"] == 12 and config["train"]["resume_every"] == 2 and config["policy"]["cameras"][0]["levels"] == ["scene", "objects"]


def test_bad_input_gives_one_line_errors(tmp_path):
    missing = tmp_path / "missing.zarr"
    assert "does not exist" in one_line_error("train", "--cache", missing, "--out", tmp_path / "r")
    cache = make_synthetic_cache(tmp_path / "c.zarr", lengths=(3, 2))
    assert "unknown levels" in one_line_error("train", "--cache", cache, "--out", tmp_path / "r", "--levels", "scene,hands")
    assert "no dense patch grid" in one_line_error("train", "--cache", cache, "--out", tmp_path / "r", "--levels", "dense")
    assert "not in the cache" in one_line_error("train", "--cache", cache, "--out", tmp_path / "r", "--camera-levels", "side=scene")
    assert "nothing to resume" in one_line_error("train", "--out", tmp_path / "r", "--resume")
    assert "holds no privileged state" in one_line_error("train", "--cache", cache, "--out", tmp_path / "r", "--levels", "none", "--privileged")
    assert not (tmp_path / "r").exists()
    root = zarr.open_group(str(cache), mode="r+")
    root.attrs["schema_version"] = 7
    assert "schema version 7" in one_line_error("train", "--cache", cache, "--out", tmp_path / "r")
    root.attrs["schema_version"] = 1
    del root["frames/action"]
    assert "has no actions" in one_line_error("train", "--cache", cache, "--out", tmp_path / "r")


def test_levels_none_trains_a_state_only_policy(small_cache, tmp_path):
    hodor("train", "--cache", small_cache, "--out", tmp_path / "run", "--steps", 2, "--levels", "none", *TINY)
    assert json.loads((tmp_path / "run" / "config.json").read_text())["policy"]["cameras"] == []
    stateless = make_synthetic_cache(tmp_path / "stateless.zarr", lengths=(3, 2), state_dim=0)
    assert "has no observation.state" in one_line_error("train", "--cache", stateless, "--out", tmp_path / "r", "--levels", "none")


def test_no_ema_checkpoints_the_raw_weights_and_resume_keeps_it(small_cache, tmp_path):
    run = tmp_path / "run"
    hodor("train", "--cache", small_cache, "--out", run, "--steps", 2, "--no-ema", *TINY)
    assert json.loads((run / "config.json").read_text())["train"]["ema"] is False
    assert not (run / "checkpoints" / "last" / "training_state" / "weights.safetensors").exists()
    assert "--ema cannot change" in one_line_error("train", "--out", run, "--steps", 4, "--ema", "--resume")
