"""Shared test setup: one thread for torch (tiny models stall when two threads fight over two busy cores),
a generated LeRobot dataset, and a way to run the `hodor` CLI in-process."""

import contextlib
import io
import os
import sys
from pathlib import Path

# Headless rendering; MuJoCo reads this when first imported, which a test module may do before hodor_sim.
os.environ.setdefault("MUJOCO_GL", "osmesa")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def toy_dataset(tmp_path_factory) -> Path:
    """A LeRobot v3.0 dataset: a video camera and an image camera, episodes of 12, 9 and 15 frames, 7-d state/action."""
    from hodor_pre.toy_dataset import write_toy_dataset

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
