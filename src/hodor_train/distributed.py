"""Data-parallel training under torchrun: which process this is, its device, and the few collectives the
training loop needs.

`torchrun --nproc-per-node N hodor train ...` starts N processes and sets RANK, WORLD_SIZE, LOCAL_RANK,
LOCAL_WORLD_SIZE, MASTER_ADDR and MASTER_PORT in their environment; `hodor train` then joins the process group
(gloo on the CPU, nccl on CUDA, each process on cuda:LOCAL_RANK) and wraps the policy in
DistributedDataParallel. Without torchrun (or with one process) nothing here does anything, and training is
the single-process loop unchanged.

How the work is split (see data.rank_rows): the batch size is the global batch; step s trains on the same
frames whatever the number of processes, each process taking an equal slice of them.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from typing import Callable, Iterator, TypeVar

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel

from hodor_schemas import HodorError, resolve_device

T = TypeVar("T")


@dataclass(frozen=True)
class Ranks:
    """Where this process stands among the processes of one data-parallel run."""

    rank: int = 0
    """0 .. world_size - 1; rank 0 alone writes the run folder."""
    world_size: int = 1
    """Processes training together (torchrun's WORLD_SIZE); 1 without torchrun."""
    local_rank: int = 0
    """Rank among the processes of this machine: the CUDA device it uses."""
    local_world_size: int = 1
    """Processes on this machine, which share its memory and cores."""

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def parallel(self) -> bool:
        return self.world_size > 1


def ranks_from_env() -> Ranks:
    """This process's Ranks from torchrun's environment variables (one process when they are absent)."""
    env = os.environ
    world = int(env.get("WORLD_SIZE", "1"))
    return Ranks(rank=int(env.get("RANK", "0")), world_size=world, local_rank=int(env.get("LOCAL_RANK", "0")),
                 local_world_size=int(env.get("LOCAL_WORLD_SIZE", str(world))))


def check_batch_size(batch_size: int, ranks: Ranks) -> None:
    """The global batch must split evenly over the processes (every process takes batch_size / world_size)."""
    if batch_size % ranks.world_size:
        raise HodorError(f"`batch_size` {batch_size} does not split over {ranks.world_size} processes: it is the global batch; "
                         f"pass a multiple of {ranks.world_size}")


def device_for(name: str, ranks: Ranks) -> torch.device:
    """The device of this process: `name` as resolve_device reads it, where under torchrun CUDA means
    cuda:LOCAL_RANK (one device per process); naming one device for all processes is refused."""
    device = resolve_device(name)
    if not ranks.parallel or device.type != "cuda":
        return device
    if device.index is not None:
        raise HodorError(f"`device` {name}: under torchrun each process uses cuda:LOCAL_RANK; use cuda (or auto)")
    if ranks.local_rank >= torch.cuda.device_count():
        raise HodorError(f"{ranks.local_world_size} processes on this machine but {torch.cuda.device_count()} CUDA devices: "
                         "pass torchrun --nproc-per-node at most the device count")
    return torch.device("cuda", ranks.local_rank)


@contextlib.contextmanager
def process_group(ranks: Ranks, device: torch.device) -> Iterator[None]:
    """Join torchrun's process group for the duration of the block (left again at its end); nothing in one
    process, or when the caller has already initialised the group."""
    if not ranks.parallel or dist.is_initialized():
        yield
        return
    if device.type == "cuda":
        torch.cuda.set_device(device)  # before nccl starts, so that its communicator binds this process's device
    dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    try:
        yield
    finally:
        dist.destroy_process_group()


def data_parallel(policy: torch.nn.Module, ranks: Ranks, device: torch.device) -> torch.nn.Module:
    """`policy` in DistributedDataParallel under torchrun (itself in one process): its gradients are averaged
    over the ranks in backward. DDP starts every rank from rank 0's weights, and the same averaged gradients
    keep them equal, and so their moving averages (hodor_train.ema). The normalisation buffers are the cache's
    statistics on every rank: nothing to broadcast.

    DDP waits for a gradient of every trainable parameter; an empty one (the camera embedding of a state-only
    policy) gets none, so it is frozen: it holds nothing to learn.
    """
    if not ranks.parallel:
        return policy
    for parameter in policy.parameters():
        if not parameter.numel():
            parameter.requires_grad_(False)
    return DistributedDataParallel(policy, device_ids=[device.index] if device.type == "cuda" else None, broadcast_buffers=False)


def run_on_main(ranks: Ranks, fn: Callable[[], T]) -> T | None:
    """Run `fn` on rank 0 only (a step that changes the run folder), the others waiting for it; a HodorError
    it raises is raised on every rank, so that all of them stop with the same one-line message rather than
    waiting for rank 0 forever. Returns fn's result on rank 0, None elsewhere."""
    if not ranks.parallel:
        return fn()
    result, failure = None, [None]
    if ranks.is_main:
        try:
            result = fn()
        except HodorError as exc:
            failure = [str(exc)]
        except BaseException as exc:
            failure = [f"rank 0 failed: {type(exc).__name__}: {exc}"]
            dist.broadcast_object_list(failure, src=0)
            raise
    dist.broadcast_object_list(failure, src=0)
    if failure[0] is not None:
        raise HodorError(failure[0])
    return result


def barrier(ranks: Ranks) -> None:
    if ranks.parallel:
        dist.barrier()


def all_sum(ranks: Ranks, values: list[float], device: torch.device) -> list[float]:
    """The sums over ranks of `values` (as float64); `values` themselves in one process."""
    if not ranks.parallel:
        return values
    total = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(total)
    return total.tolist()


def share_of_targets(ranks: Ranks, is_pad: torch.Tensor) -> torch.Tensor | float:
    """This rank's fraction of the global batch's target actions that are not padding (1 in one process).

    The loss is the mean over the global batch's targets. Each rank's masked_mse is a mean over its own, and
    DDP averages gradients over ranks: scaling rank r's loss by world_size x share_r makes that average the
    gradient of the global mean even when ranks hold different numbers of padded targets (horizon > 1).
    """
    if not ranks.parallel:
        return 1.0
    mine = (~is_pad).sum().to(torch.float64)  # on the device: no host synchronisation
    total = mine.clone()
    dist.all_reduce(total)
    return mine / total


def dropout_seed(seed: int, ranks: Ranks, step: int) -> int:
    """The torch seed of `step` on this rank of a data-parallel run.

    One process draws its dropout masks from one stream, saved with checkpoints. Under torchrun every rank
    needs a stream of its own (the same masks on every rank would repeat over the global batch), and a stream
    keyed by (seed, rank, step) resumes exactly with no per-rank state in the checkpoint, whatever the number
    of processes the run is resumed with.
    """
    return int(np.random.SeedSequence([seed, ranks.rank, step]).generate_state(1, np.uint64)[0] >> 1)
