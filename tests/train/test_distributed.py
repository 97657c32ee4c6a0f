"""Data-parallel training under torchrun: every rank's share of the global batches, and two CPU processes (gloo)
training as one process does, with a checkpoint that the single-process code loads."""

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel

from hodor_cli import train_cmd  # noqa: F401 (registers `train` on the app)
from hodor_cli.base import app
from hodor_schemas import HodorError
from hodor_train.data import BatchOrder, CacheData, open_training_cache, rank_rows
from hodor_train.distributed import Ranks, data_parallel
from hodor_train.policy import SlotTreePolicy
from hodor_train.train import load_run, train

BIN = Path(sys.executable).parent


def frames(windows, n):
    """The first n frames of a stream of windows."""
    return np.concatenate(list(itertools.islice(windows, n)))[:n]


def test_the_ranks_slices_of_the_frame_stream_are_the_global_batches():
    order = BatchOrder(np.arange(100), seed=3, block_frames=5, shuffle_blocks=2)  # windows of 10 frames
    B, world, steps = 12, 3, 16  # batches straddle windows and epochs
    stream = frames(order.windows(4 * B), steps * B)  # from step 4 on, as a resumed run
    parts = [frames(rank_rows(order.windows(4 * B), B, Ranks(rank, world)), steps * B // world).reshape(steps, B // world)
             for rank in range(world)]  # (steps, b) each
    np.testing.assert_array_equal(np.concatenate(parts, 1).ravel(), stream)


def _cat(batches):
    """Batches (nested dicts of tensors) put side by side along the frame dimension."""
    first = batches[0]
    if isinstance(first, dict):
        return {key: _cat([b[key] for b in batches]) for key in first}
    return torch.cat(batches)


def _assert_equal(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            _assert_equal(a[key], b[key])
    else:
        assert torch.equal(a, b)


@pytest.mark.parametrize("load", ["memory", "stream"])
def test_two_ranks_batches_side_by_side_are_the_single_process_batches(small_cache, tmp_path, configs, load):
    # Windows of 8 frames and batches of 16 (two ranks of 8), horizon 3 (padded targets), from step 3 on; three
    # validation episodes (26 frames or more: two batches or more).
    cfg, policy_cfg = configs(small_cache, tmp_path, policy={"horizon": 3}, block_frames=4, shuffle_blocks=2, load=load,
                              read_workers=0, val_fraction=0.5, batch_size=16)
    root = open_training_cache(small_cache)
    one = CacheData(root, policy_cfg, cfg)
    ranks = [CacheData(root, policy_cfg, cfg, Ranks(r, 2)) for r in range(2)]
    with one.train_batches(3) as single, ranks[0].train_batches(3) as r0, ranks[1].train_batches(3) as r1:
        for _ in range(8):  # several epochs of the training frames
            parts = [next(r0), next(r1)]
            assert [len(p["action"]) for p in parts] == [8, 8]
            _assert_equal(_cat(parts), next(single))
    # Validation: batches of 16 frames dealt out to the ranks in turn.
    val = list(one.val_batches())
    own = [list(data.val_batches()) for data in ranks]
    assert len(val) >= 2 and [len(o) for o in own] == [len(val[0::2]), len(val[1::2])]
    for a, b in zip([*own[0], *own[1]], [*val[0::2], *val[1::2]]):
        _assert_equal(a, b)
    for data in (one, *ranks):
        data.close()


def test_a_global_batch_that_does_not_split_over_the_processes_is_refused(small_cache, tmp_path, configs, monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "0")
    with pytest.raises(HodorError, match="`batch_size` 15 does not split over 2 processes") as err:
        train(*configs(small_cache, tmp_path / "run", batch_size=15), progress=False, log=lambda message: None)
    assert "\n" not in str(err.value) and not (tmp_path / "run").exists()


@pytest.fixture
def one_process_group():
    """A gloo process group of this process alone, in which DDP runs as it does on every rank of a larger one."""
    dist.init_process_group("gloo", store=dist.HashStore(), rank=0, world_size=1)
    yield
    dist.destroy_process_group()


@pytest.mark.parametrize("levels,policy", [
    ("scene,objects,parts", {}),
    ("scene,objects", {"head": "cls", "head_hidden": (32,)}),
    ("dense", {"use_state": False}),
    ("scene,objects,parts", {"camera_levels": ("wrist=scene",), "horizon": 3}),
    ("none", {}),  # its camera embedding of no cameras is an empty parameter, which no loss reaches
])
def test_every_ablation_trains_in_ddp(small_cache, tmp_path, configs, random_batch, one_process_group, levels, policy):
    # DDP waits for the gradient of every trainable parameter: one that the loss does not reach stops the
    # second step with an error. Ranks(0, 2) makes data_parallel wrap the policy as under torchrun.
    _, policy_cfg = configs(small_cache, tmp_path, levels=levels, policy=policy)
    model = data_parallel(SlotTreePolicy(policy_cfg), Ranks(0, 2), torch.device("cpu"))
    assert isinstance(model, DistributedDataParallel)
    for seed in range(2):
        loss, _ = model(random_batch(policy_cfg, seed=seed))
        loss.backward()
    assert all(p.grad is not None for p in model.module.parameters() if p.requires_grad)


ARGS = ["--width", "32", "--heads", "2", "--hidden", "32", "--batch-size", "16", "--horizon", "3", "--dropout", "0",
        "--log-every", "5", "--val-every", "25", "--save-every", "25", "--no-progress"]
"""A tiny run of global batches of 16 frames; horizon 3, so that the ranks hold different numbers of padded
targets; no dropout, whose masks are drawn per rank and so cannot match one process's."""

# Two processes reduce in another order than one: each averages the gradients of its 8 frames and gloo adds
# the two halves, where one process sums 16 frames at once. The float32 results differ in their last bits
# (about 1e-7 relative per step, measured below 1e-6 after 50 steps); the tolerance leaves a wide margin over
# that and is still far below what a wrong split of the batch or a wrong weighting of the ranks gives (the
# batches or the gradient change by percents, and with them the loss after a few steps).
RTOL = 1e-4


def torchrun(*args, timeout=600):
    """`torchrun --standalone --nproc-per-node 2 hodor ARGS` on the CPU (gloo); returns the finished process."""
    command = [str(BIN / "torchrun"), "--standalone", "--nproc-per-node", "2", str(BIN / "hodor"), *map(str, args)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "CUDA_VISIBLE_DEVICES": ""}
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout, env=env)


def hodor(*args):
    app([str(a) for a in args], standalone_mode=False)


def metrics(run):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def assert_same_curves(a, b):
    assert [r["step"] for r in a] == [r["step"] for r in b]
    for x, y in zip(a, b):
        for key in ("loss", "grad_norm", "val_loss", "val_raw_loss", "val_mean_action_loss"):
            assert (key in x) == (key in y), key
            if key in x:
                assert x[key] == pytest.approx(y[key], rel=RTOL), (x["step"], key)


def actions(run, rows):
    """The single-process code's actions (B, H, A) from a run's last checkpoint for the cache frames `rows`."""
    cfg, policy_cfg = load_run(run)
    with CacheData(open_training_cache(cfg.cache), policy_cfg, cfg) as data:
        return SlotTreePolicy.from_pretrained(run).predict_action_chunk(data.frames_batch(rows))


@pytest.mark.slow
def test_two_cpu_processes_train_as_one_and_resume(small_cache, tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    done = torchrun("train", "--cache", small_cache, "--out", two, "--steps", 50, *ARGS)
    assert done.returncode == 0, done.stdout + done.stderr
    assert (two / "checkpoints" / "last" / "model.safetensors").is_file()
    assert done.stdout.count("step 50:") == 1  # rank 0 alone logs
    hodor("train", "--cache", small_cache, "--out", one, "--steps", 50, *ARGS)
    assert_same_curves(metrics(two), metrics(one))
    assert json.loads((two / "config.json").read_text())["processes"] == 2
    assert {p.name for p in (two / "checkpoints").iterdir()} == {p.name for p in (one / "checkpoints").iterdir()}

    # The checkpoint is the single-process one: the same tensor names (no DDP `module.` prefix), the same actions.
    loaded = SlotTreePolicy.from_pretrained(two)
    assert loaded.state_dict().keys() == SlotTreePolicy.from_pretrained(one).state_dict().keys()
    rows = np.arange(0, 64, 3)
    torch.testing.assert_close(actions(two, rows), actions(one, rows), rtol=RTOL, atol=RTOL)

    # Resumed under torchrun: the same batches, schedule and optimizer state as one process resumed.
    done = torchrun("train", "--out", two, "--steps", 60, "--resume", "--no-progress")
    assert done.returncode == 0, done.stdout + done.stderr
    hodor("train", "--out", one, "--steps", 60, "--resume", "--no-progress")
    assert_same_curves(metrics(two), metrics(one))
    torch.testing.assert_close(actions(two, rows), actions(one, rows), rtol=RTOL, atol=RTOL)

    # A refusal on rank 0 (it alone checks the run folder) stops every rank with its one-line message.
    done = torchrun("train", "--cache", small_cache, "--out", two, "--steps", 10, *ARGS, timeout=300)
    assert done.returncode != 0 and (done.stdout + done.stderr).count("already exists: pass --resume") == 2
