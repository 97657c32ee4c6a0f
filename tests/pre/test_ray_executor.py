"""`hodor precompute --executor ray`: Ray actors write the very cache the local executor writes, also when a worker
process is killed in the middle of an episode and when some episodes were done before; a worker's user error comes
back as itself; the executor's bad settings are user errors, one line from the command line."""

import shutil
import sys

import numpy as np
import pytest
import zarr

from hodor_cli.app import HODOR_ERROR_EXIT
from hodor_pre.precompute_config import ExecutorConfig, resolve_config
from hodor_pre.precompute import run_precompute
from hodor_testing.toy_dataset import ToyDatasetConfig, write_toy_dataset
from hodor_schemas import HodorError

ARGS = ["--preset", "tiny-random", "--objects", "red block,blue bowl"]
LENGTHS = (6, 4, 5)
KILLED_EPISODE = 1
"""The episode whose worker is killed once, right after it wrote its first camera's rows."""


def precompute(dataset, out, **executor):
    cfg = resolve_config("tiny-random", {"objects": "red block,blue bowl"})
    return run_precompute(str(dataset), out, cfg, echo=lambda *_: None, executor=ExecutorConfig(**executor))


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    return write_toy_dataset(tmp_path_factory.mktemp("small") / "ds", ToyDatasetConfig(episode_lengths=LENGTHS, image_size=48))


@pytest.fixture(scope="module")
def local_cache(small_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "cache.zarr"
    precompute(small_dataset, out)
    return out


def _kill_once_hook(arm, killed, first_row):
    """A setup hook for Ray's worker processes (not hodor's code path): once `arm` exists, the first worker to write
    the first camera of the episode starting at row `first_row` is SIGKILLed after that write, leaving the episode
    half written and not done; `killed` records that it happened, so the worker Ray restarts is left alone."""

    def hook():
        import os
        import signal

        from hodor_pre import episodes

        write = episodes.write_tree

        def write_then_die(root, camera, rows, tree):
            write(root, camera, rows, tree)
            if rows.start == first_row and os.path.exists(arm) and not os.path.exists(killed):
                open(killed, "w").close()
                os.kill(os.getpid(), signal.SIGKILL)

        episodes.write_tree = write_then_die

    return hook


@pytest.fixture(scope="module")
def ray_cluster(tmp_path_factory):
    """A local Ray of two CPUs, which the Ray executor uses as it is (and leaves running); its workers carry the kill
    hook, disarmed until a test creates `arm`."""
    ray = pytest.importorskip("ray")
    where = tmp_path_factory.mktemp("kill")
    arm, killed = where / "arm", where / "killed"
    hook = _kill_once_hook(str(arm), str(killed), sum(LENGTHS[:KILLED_EPISODE]))
    ray.init(num_cpus=2, include_dashboard=False, runtime_env={"worker_process_setup_hook": hook})
    yield arm, killed
    ray.shutdown()


def _arrays(path) -> dict[str, np.ndarray]:
    members = zarr.open_group(str(path), mode="r").members(max_depth=None)
    return {name: member[...] for name, member in members if isinstance(member, zarr.Array)}


def assert_same_cache(expected, actual) -> None:
    """Every array under the root group equal, and every attribute but the creation time."""
    a, b = _arrays(expected), _arrays(actual)
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(b[name], a[name], err_msg=name)
    attrs = lambda path: {k: v for k, v in zarr.open_group(str(path), mode="r").attrs.asdict().items() if k != "created_at"}  # noqa: E731
    assert attrs(actual) == attrs(expected)


@pytest.mark.slow
def test_ray_cache_equals_the_local_one(ray_cluster, local_cache, small_dataset, tmp_path):
    summary = precompute(small_dataset, tmp_path / "ray.zarr", executor="ray", workers=2)
    assert (summary.episodes_done, summary.episodes_skipped, summary.frames) == (3, 0, 15)
    assert summary.stages["backbone"] > 0  # the workers' stage times come back
    assert_same_cache(local_cache, tmp_path / "ray.zarr")


@pytest.mark.slow
def test_a_worker_killed_mid_episode_is_retried_to_the_same_cache(ray_cluster, local_cache, small_dataset, tmp_path):
    arm, killed = ray_cluster
    arm.touch()
    try:
        summary = precompute(small_dataset, tmp_path / "killed.zarr", executor="ray", workers=2)
    finally:
        arm.unlink()
    assert killed.exists(), "a worker should have been killed"
    assert summary.episodes_done == 3
    assert_same_cache(local_cache, tmp_path / "killed.zarr")


@pytest.mark.slow
def test_ray_resumes_a_cache_skipping_its_done_episodes(ray_cluster, local_cache, small_dataset, tmp_path, monkeypatch):
    from hodor_pre.encoder import SlotTreeEncoder

    encode, calls = SlotTreeEncoder.encode_episode, []

    def fail_in_the_second_episode(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 3:  # two cameras per episode: the second episode's first camera
            raise RuntimeError("power cut")
        return encode(self, *args, **kwargs)

    out = tmp_path / "resumed.zarr"
    with monkeypatch.context() as patch:  # the local executor, in this process, stops after the first episode
        patch.setattr(SlotTreeEncoder, "encode_episode", fail_in_the_second_episode)
        with pytest.raises(RuntimeError, match="power cut"):
            precompute(small_dataset, out)
    assert zarr.open_group(str(out), mode="r")["episodes/done"][:].tolist() == [True, False, False]
    summary = precompute(small_dataset, out, executor="ray", workers=2)
    assert (summary.episodes_done, summary.episodes_skipped, summary.frames) == (2, 1, 9)  # episodes 1 and 2 only
    assert_same_cache(local_cache, out)


@pytest.mark.slow
def test_a_workers_user_error_comes_back_as_itself(ray_cluster, small_dataset, tmp_path):
    from ray.exceptions import RayTaskError

    broken = tmp_path / "broken"
    shutil.copytree(small_dataset, broken)
    video = next((broken / "videos").rglob("*.mp4"))
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 3])
    cfg = resolve_config("tiny-random", {"objects": "red block,blue bowl"})
    with pytest.raises(HodorError, match="video of episode .* cannot be decoded") as raised:
        run_precompute(str(broken), tmp_path / "c.zarr", cfg, cameras=["observation.images.top"], echo=lambda *_: None,
                       executor=ExecutorConfig("ray"))
    assert not isinstance(raised.value, RayTaskError)  # the worker's own error, which the CLI prints as one line


@pytest.mark.parametrize(
    "settings, needles",
    [
        ({"executor": "dask"}, ["`executor`", "local, ray", "'dask'"]),
        ({"address": "auto"}, ["`address`", "`executor` ray"]),
        ({"workers": 2}, ["`workers`", "`executor` ray"]),
        ({"gpus_per_worker": 1}, ["`gpus_per_worker`", "`executor` ray"]),
        ({"executor": "ray", "workers": 0}, ["`workers`", "at least 1"]),
        ({"executor": "ray", "gpus_per_worker": -1}, ["`gpus_per_worker`", "0 or more"]),
    ],
)
def test_bad_executor_settings(settings, needles):
    with pytest.raises(HodorError) as raised:
        ExecutorConfig(**settings)
    for needle in needles:
        assert needle in str(raised.value)


def test_ray_executor_without_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed: find_spec finds nothing, import fails
    with pytest.raises(HodorError, match=r"Ray.*pip install -e '\.\[scale\]'"):
        ExecutorConfig("ray")


# -- the command line -------------------------------------------------------------------------------------

def _one_line_error(result, *needles):
    code, _, err = result
    lines = [line for line in err.strip().splitlines() if line.startswith("error:")]
    assert code == HODOR_ERROR_EXIT and len(lines) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.mark.parametrize(
    "options, needle",
    [
        (["--executor", "dask"], "--executor must be one of local, ray, not 'dask'"),
        (["--address", "auto"], "--address is an option of the Ray executor: add --executor ray"),
    ],
)
def test_bad_executor_options_are_one_line_errors(cli, small_dataset, tmp_path, options, needle):
    _one_line_error(cli("precompute", "--dataset", small_dataset, "--out", tmp_path / "c.zarr", *ARGS, *options), needle)
    assert not (tmp_path / "c.zarr").exists()


def test_executor_ray_without_ray_is_a_one_line_error(cli, small_dataset, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    _one_line_error(cli("precompute", "--dataset", small_dataset, "--out", tmp_path / "c.zarr", *ARGS, "--executor", "ray"),
                    "pip install -e '.[scale]'")


@pytest.mark.slow
def test_precompute_on_ray_from_the_command_line(ray_cluster, cli, small_dataset, tmp_path):
    code, stdout, err = cli("precompute", "--dataset", small_dataset, "--out", tmp_path / "c.zarr", *ARGS, "--executor", "ray",
                            "--workers", "2", "--episodes", "1", "--cameras", "observation.images.wrist")
    assert code == 0, err
    assert "1 episodes (4 frames) encoded, 0 already done" in stdout
    assert zarr.open_group(str(tmp_path / "c.zarr"), mode="r")["episodes/done"][:].tolist() == [True]
