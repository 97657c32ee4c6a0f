"""Shared test setup: one thread for torch (tiny models stall when two threads fight over two busy cores),
a generated LeRobot dataset, a way to run the `hodor` CLI in-process, and an S3 bucket on a local server."""

import contextlib
import io
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
import uuid
from pathlib import Path

# Headless rendering; MuJoCo reads this when first imported, which a test module may do before hodor_sim.
os.environ.setdefault("MUJOCO_GL", "osmesa")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def toy_dataset(tmp_path_factory) -> Path:
    """A LeRobot v3.0 dataset: a video camera and an image camera, episodes of 12, 9 and 15 frames, 7-d state/action."""
    from hodor_testing.toy_dataset import write_toy_dataset

    return write_toy_dataset(tmp_path_factory.mktemp("data") / "toy")


def run_cli(*args: str) -> tuple[int, str, str]:
    """Run `hodor ARGS` in this process; returns (exit code, stdout, stderr)."""
    from hodor_cli.app import main

    out, err = io.StringIO(), io.StringIO()
    argv = sys.argv
    sys.argv = ["hodor", *map(str, args)]
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    finally:
        sys.argv = argv
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="session")
def cli():
    return run_cli


@pytest.fixture(scope="session")
def moto_endpoint():
    """The URL of an S3-compatible server (moto's, `moto_server`) on a free port of 127.0.0.1, run for the session."""
    pytest.importorskip("s3fs")
    server = Path(sys.executable).with_name("moto_server")
    if not server.exists():
        pytest.skip("moto_server is not installed (the scale extra)")
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    proc = subprocess.Popen([str(server), "-H", "127.0.0.1", "-p", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120  # moto starts in seconds, more on a loaded machine
    try:
        while True:
            try:
                urllib.request.urlopen(url, timeout=2).close()
                break
            except urllib.error.HTTPError:
                break  # it answers (an unsigned request may be refused)
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"moto_server did not answer on {url}") from None
                time.sleep(0.2)
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=30)


@pytest.fixture
def s3_bucket(moto_endpoint, monkeypatch) -> str:
    """A new, empty bucket on the moto server, with the environment's endpoint and (dummy) credentials set as a
    user would set them for a real store; its URL, s3://NAME."""
    import s3fs

    monkeypatch.setenv("AWS_ENDPOINT_URL", moto_endpoint)
    monkeypatch.setenv("AWS_ACCESS_KEY_ID", "testing")
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", "testing")
    monkeypatch.setenv("AWS_DEFAULT_REGION", "us-east-1")
    monkeypatch.delenv("AWS_PROFILE", raising=False)
    # fsspec keeps filesystems by their arguments, not by the environment: start from new ones, as a new process would.
    s3fs.S3FileSystem.clear_instance_cache()
    name = f"hodor-{uuid.uuid4().hex[:12]}"
    s3fs.S3FileSystem().mkdir(name)
    yield f"s3://{name}"
    s3fs.S3FileSystem.clear_instance_cache()


@pytest.fixture(scope="session")
def skilled_policy(tmp_path_factory):
    """`get(task)` -> the last checkpoint of a state-only policy of `task` trained on the fixed layout (600 steps on 10
    recorded demonstrations, 32 px frames, offline cache), made once per task and session: it succeeds from most
    starts there, and with the furniture moved by a few cm (which it cannot see) from some starts and not others."""
    made = {}

    def get(task: str) -> Path:
        if task not in made:
            folder = tmp_path_factory.mktemp(f"skilled-{task.replace(' ', '-')}")
            for args in (
                ("sim", "record", "--task", task, "--episodes", "10", "--seed", "0", "--out", folder / "ds", "--image-size", "32"),
                ("precompute", "--dataset", folder / "ds", "--out", folder / "c.zarr", "--preset", "offline", "--input-size", "32",
                 "--mask-size", "8"),
                ("train", "--cache", folder / "c.zarr", "--out", folder / "run", "--levels", "none", "--steps", "600", "--width", "64",
                 "--val-fraction", "0", "--device", "cpu", "--no-progress"),
            ):
                code, _, err = run_cli(*args)
                assert code == 0, err
            made[task] = folder / "run" / "checkpoints" / "last"
        return made[task]

    return get
