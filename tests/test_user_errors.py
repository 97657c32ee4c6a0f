"""What a user can get wrong leaves the library as a HodorError: the CLI prints it as one line and exits 2
(any other exception exits 1), and callers decide by the error's type, never by its message."""

import json

import pytest
import zarr

from hodor_cli.app import HODOR_ERROR_EXIT
from hodor_schemas import CacheError, HodorError, InterruptedCacheError, open_cache
from hodor_testing.synthetic_cache import make_synthetic_cache

WRIST = "observation.images.wrist"
PRECOMPUTE = ["--preset", "tiny-random", "--objects", "red block", "--episodes", "1", "--cameras", WRIST]


def user_error(result, *needles) -> str:
    """The single `error:` line of a command that failed with a HodorError (exit code 2)."""
    code, _, err = result
    lines = err.strip().splitlines()
    assert code == HODOR_ERROR_EXIT and len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize(
    "option, value, needle",
    [
        ("--device", "tpu:x", "--device 'tpu:x' is not a device"),
        ("--episodes", "5-3", "--episodes selects no episode"),
        ("--max-parts", "-1", "--max-parts -1"),
        ("--part-inside", "1.5", "--part-inside 1.5"),
        ("--points-per-side", "0", "--points-per-side 0"),
        ("--points-per-object", "-1", "--points-per-object -1"),
        ("--input-size", "0", "--input-size 0"),
        ("--mask-size", "0", "--mask-size 0"),
        ("--tracker", "xmem", "--tracker must be one of propagate, sam2, not 'xmem'"),
    ],
)
def test_bad_precompute_option_is_a_one_line_user_error(cli, toy_dataset, tmp_path, option, value, needle):
    out = tmp_path / "c.zarr"
    user_error(cli("precompute", "--dataset", toy_dataset, "--out", out, *PRECOMPUTE, option, value), needle)
    assert not out.exists()


def test_unreadable_model_files_are_user_errors(cli, toy_dataset, tmp_path):
    sam = tmp_path / "sam_vit_b_01ec64.pth"
    sam.write_bytes(b"not a checkpoint")
    run = ("precompute", "--dataset", toy_dataset, "--out", tmp_path / "c.zarr")
    user_error(cli(*run, *PRECOMPUTE, "--sam", sam), "SAM checkpoint", "official segment-anything checkpoint")
    user_error(cli(*run, "--preset", "tiny-random", "--entity-model", tmp_path / "no-model"), "cannot load entity model")
    user_error(cli(*run, *PRECOMPUTE, "--tracker", "sam2", "--sam2-model", tmp_path / "no-model"), "cannot load SAM 2 video model")
    user_error(cli(*run, *PRECOMPUTE, "--boxes", tmp_path), "cannot be read", "--boxes")
    (tmp_path / "boxes.json").write_text("[1, 2]")
    user_error(cli(*run, *PRECOMPUTE, "--boxes", tmp_path / "boxes.json"), "must map episode -> camera -> entity")


def test_damaged_checkpoint_is_a_user_error(cli, tmp_path):
    folder = tmp_path / "ckpt"
    folder.mkdir()
    (folder / "model.safetensors").write_bytes(b"\0" * 16)
    (folder / "config.json").write_text('{"format": "hodor-policy", ')  # cut off while copying
    user_error(cli("eval", "--checkpoint", folder, "--task", "microwave", "--out", tmp_path / "r.json"),
               "config.json is not valid JSON", "checkpoint is damaged")


def test_train_on_an_unknown_device_is_a_user_error(cli, tmp_path):
    cache = make_synthetic_cache(tmp_path / "c.zarr", lengths=(3, 2))
    user_error(cli("train", "--cache", cache, "--out", tmp_path / "run", "--device", "cuda:x"), "--device 'cuda:x'")


def test_weights_of_another_policy_are_a_user_error(tmp_path):
    from hodor_schemas import spec_from_cache
    from hodor_train.config import policy_config_for_cache
    from hodor_train.policy import SlotTreePolicy

    spec = spec_from_cache(open_cache(make_synthetic_cache(tmp_path / "c.zarr", lengths=(3, 2))))
    small, large = (SlotTreePolicy(policy_config_for_cache(spec, width=w, heads=2, head_hidden=(32,))) for w in (32, 64))
    small.save_pretrained(tmp_path / "a")
    large.save_pretrained(tmp_path / "b")
    (tmp_path / "b" / "model.safetensors").replace(tmp_path / "a" / "model.safetensors")
    with pytest.raises(HodorError, match="holds the weights of another policy") as err:
        SlotTreePolicy.from_pretrained(tmp_path / "a")
    assert "\n" not in str(err.value)
    (tmp_path / "a" / "model.safetensors").write_bytes(b"truncated")
    with pytest.raises(HodorError, match="cannot be read .*checkpoint is damaged"):
        SlotTreePolicy.from_pretrained(tmp_path / "a")


def test_an_interrupted_cache_has_its_own_type(tmp_path):
    cache = make_synthetic_cache(tmp_path / "c.zarr", lengths=(3, 2))
    zarr.open_group(str(cache), mode="r+").attrs["layout_complete"] = False
    with pytest.raises(InterruptedCacheError, match="interrupted while being created") as err:
        open_cache(cache, require_complete=False)
    assert isinstance(err.value, CacheError)  # callers that catch CacheError keep working
    zarr.open_group(str(cache), mode="r+").attrs["layout_complete"] = True
    (cache / "zarr.json").write_text(json.dumps({"not": "zarr"}))
    with pytest.raises(CacheError) as err:
        open_cache(cache)
    assert not isinstance(err.value, InterruptedCacheError)


@pytest.mark.parametrize(
    "raised, code, line",
    [
        (RuntimeError("boom"), 1, "error: RuntimeError: boom (run with --debug for the traceback)"),
        (KeyboardInterrupt(), 130, "interrupted: run the same command again to resume where it stopped"),
        (OSError(28, "No space left on device"), 1,
         "error: no space left on the disk of {out}: free some there (df -h), then run the same command again to resume"),
    ],
)
def test_the_exit_paths_print_one_line_and_the_traceback_only_with_debug(cli, tmp_path, monkeypatch, raised, code, line):
    """An unexpected error, Ctrl-C and a full disk (whose write error names no file: the line names --out) end the
    command with one line and their own exit status; --debug adds the traceback (click keeps Ctrl-C's to itself)."""
    cache = make_synthetic_cache(tmp_path / "c.zarr", lengths=(3, 2))

    def fail(*args, **kwargs):
        raise raised

    monkeypatch.setattr("hodor_train.train.train", fail)
    args = ("train", "--cache", cache, "--out", tmp_path / "run", "--steps", "1", "--device", "cpu", "--no-progress")
    result_code, _, err = cli(*args)
    assert (result_code, err.strip().splitlines()) == (code, [line.format(out=tmp_path / "run")])
    result_code, _, err = cli("--debug", *args)
    assert result_code == code and err.strip().splitlines()[-1] == line.format(out=tmp_path / "run")
    assert ("Traceback (most recent call last)" in err) == (not isinstance(raised, KeyboardInterrupt))
