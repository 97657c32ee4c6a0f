"""`hodor precompute --executor ray`: a cache's episodes encoded by Ray actors, on this machine or a Ray cluster.

The driver (`run_precompute`) creates the cache as it does for the local executor and, once every episode is done,
packs it and computes its statistics; in between, actors encode whole episodes (episodes.py), each writing only its
episode's rows and, last, its done mark. An `ActorPool` hands each idle actor the next episode, so that episodes of
unequal length balance out.

Actors rather than tasks: an actor loads the models once and encodes many episodes, where a task per episode would load
them for every episode (the paper preset's models take tens of seconds). A worker process that dies (killed, out of
memory, its node lost) is restarted by Ray, which builds its models again (`max_restarts`), and the episode it held is
submitted again (`max_task_retries`); the retry rewrites that episode from scratch, which the ledger makes safe: its
done mark was not set. An error raised by the encoding itself (a video that cannot be decoded) is not retried, since it
would fail again: it ends the run as it does with the local executor, and a rerun resumes from the episodes done.

Ray is imported here only, inside the functions, so that the local executor runs without it.
"""

from __future__ import annotations

import copy
import dataclasses
import os
from collections.abc import Callable

from hodor_schemas import HodorError
from hodor_schemas.errors import describe

from .precompute_config import ExecutorConfig
from .source_types import StageTimer
from .episodes import EncodeJob, EpisodeEncoder, EpisodeResult

RETRIES = 3
"""Restarts of an actor whose process died, and resubmissions of the episode it was encoding; bounded, so that an
episode that kills every worker it reaches (by running it out of memory) ends the run instead of looping."""


class EpisodeWorker:
    """The state of one Ray actor: the dataset, the models and the cache, opened once from the job."""

    def __init__(self, job: EncodeJob) -> None:
        # Opened by the first episode, not here: Ray keeps an error raised in a method (a dataset missing on this node)
        # for the driver to read, one raised while the actor is created only as text. The job is copied since Ray hands
        # its numpy arrays (the plan's) over read-only, straight from its object store, and the encoder makes tensors of them.
        self.job, self.encoder = copy.deepcopy(job), None
        self.reported: dict[str, float] = {}

    def encode(self, pos: int) -> tuple[EpisodeResult, dict[str, float]]:
        """Encode the episode at position `pos`; with the seconds per stage spent since the last call (the first call's
        include loading the models)."""
        if self.encoder is None:
            self.encoder = EpisodeEncoder.open(self.job)
        result = self.encoder.encode(pos)
        seconds = dict(self.encoder.pipeline.timer.seconds)
        spent = {stage: s - self.reported.get(stage, 0.0) for stage, s in seconds.items()}
        self.reported = seconds
        return result, spent


def encode_on_ray(job: EncodeJob, todo: list[int], options: ExecutorConfig, timer: StageTimer,
                  progress: Callable[[int], object]) -> list[EpisodeResult]:
    """Encode the episodes at positions `todo` on Ray actors. `progress(n)` after each episode, n its frames times
    cameras; every worker's seconds per stage are added to `timer` (summed over the workers)."""
    import ray
    from ray.exceptions import RayActorError, RayTaskError
    from ray.util import ActorPool

    if not todo:
        return []
    started = _connect(options)
    actors = []
    try:
        workers = _worker_count(options, len(todo), check_gpus=started and options.address is None)
        # Ray shows each actor the GPUs it holds as cuda:0...; an actor without one runs on the CPU.
        job = dataclasses.replace(job, cfg=dataclasses.replace(job.cfg, device="cuda" if options.gpus_per_worker > 0 else "cpu"))
        worker = ray.remote(EpisodeWorker).options(
            num_cpus=1, num_gpus=options.gpus_per_worker, max_restarts=RETRIES, max_task_retries=RETRIES,
        )
        actors = [worker.remote(job) for _ in range(workers)]
        results = []
        for result, spent in ActorPool(actors).map_unordered(lambda actor, pos: actor.encode.remote(pos), todo):
            for stage, seconds in spent.items():
                timer.seconds[stage] += seconds
            progress(result.frames * len(job.cameras))
            results.append(result)
        return results
    except RayTaskError as exc:
        if isinstance(exc.cause, HodorError):
            raise exc.cause from None  # a worker's user error (a video that cannot be decoded): its one line
        raise
    except RayActorError as exc:
        raise HodorError(
            f"a Ray worker died more often than its {RETRIES} restarts allow ({describe(exc)}): the episodes done "
            "are kept, so run again to resume, with fewer `workers` if they ran out of memory (the Ray logs say)"
        ) from None
    finally:
        for actor in actors:
            ray.kill(actor)
        if started:
            ray.shutdown()


def _connect(options: ExecutorConfig) -> bool:
    """Connect to the cluster of --address, or start Ray here; whether this call did (and so shuts it down after). A Ray
    this process already runs (ray.init by the caller) is used as it is and left running."""
    import ray

    if ray.is_initialized():
        return False
    if options.address is not None:
        try:
            ray.init(address=options.address)
        except ConnectionError as exc:
            raise HodorError(
                f"cannot connect to the Ray cluster at {options.address} ({describe(exc, 120)}): start it with "
                "`ray start --head` or correct `address`"
            ) from None
        return True
    # One CPU for each actor is all the Ray started here needs: the actors are all it runs. (Ray Data, not used here,
    # would need free CPUs for its read tasks besides its actors' or hang: ray issue 44687.)
    ray.init(num_cpus=options.workers or os.cpu_count(), include_dashboard=False)
    return True


def _worker_count(options: ExecutorConfig, episodes: int, check_gpus: bool) -> int:
    """--workers, or as many actors as the cluster's CPUs (or GPUs) hold; never more than the episodes to encode, since
    an actor without one would only load the models. `check_gpus`: refuse more GPUs than the cluster has, where it
    cannot grow (a Ray started here; a cluster with an autoscaler adds nodes for actors that are pending)."""
    import ray

    resources = ray.cluster_resources()
    gpus = options.gpus_per_worker
    held = resources.get("GPU", 0.0) / gpus if gpus else resources.get("CPU", 0.0)
    workers = min(options.workers or max(1, int(held)), episodes)
    if check_gpus and gpus and workers * gpus > resources.get("GPU", 0.0):
        raise HodorError(
            f"{workers} workers with `gpus_per_worker` {gpus:g} need {workers * gpus:g} GPUs and this machine has "
            f"{resources.get('GPU', 0.0):g}: lower `workers` or `gpus_per_worker` (0 runs the workers on the CPU)"
        )
    return workers
