"""`hodor bench kitchen`: the paper's comparison in the Franka Kitchen, from recording to report.

For every task of the profile: record demonstrations once (`hodor sim record`), precompute one cache of
every simulator object with the `offline` preset (one backbone pass shared by all representations), then
train each representation on the first n demonstrations for each demonstration count and seed, and
evaluate every periodic checkpoint closed loop in each scene. The representations (`hodor`, its three
ablations, and the state-only and no-state baselines that bracket them) are the profile's choice among
`hodor_bench.representations.REPRESENTATIONS`.

Demonstrations are recorded in the profile's kitchen layout, and a policy is evaluated in its recording's
(`KitchenConfig.for_recording`). All rollouts of a task start from the same seeds (EVAL_SEED + i), in every
scene, for every policy; in the random layout the seed also places the furniture, so every policy meets the
same layouts, none of them demonstrated. Each finished piece (dataset, cache, training run, evaluation) is
kept in `DIR`, and a rerun skips it, so an interrupted bench resumes. Training and evaluation jobs run in
`workers` processes of one thread each.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, replace
from multiprocessing import get_context
from pathlib import Path

from hodor_pre.precompute_config import resolve_config
from hodor_pre.precompute import run_precompute
from hodor_schemas import HodorError, spec_from_cache
from hodor_schemas.files import write_text_atomic
from hodor_sim import SIM_META
from hodor_sim.furniture import DEFAULT_RANGE
from hodor_sim.kitchen import recorded_action_space
from hodor_sim.record import RecordConfig, record
from hodor_train.checkpoint import CONFIG_NAME
from hodor_train.config import TrainConfig
from hodor_train.data import open_training_cache
from hodor_train.train import train

from .agents import load_policy
from .evaluate import evaluate
from .report import write_report
from .representations import REPRESENTATIONS, policy_config

RESUME_EVERY = 1000
"""Steps between a run's resume points: a bench killed without warning (a machine taken back) retrains at most
these steps of each run in flight (a HODOR run of 20 000 steps takes about 40 minutes on one core)."""
EVAL_SEED = 100_000
"""First seed of the evaluation episodes; recordings use seeds from 0, so no evaluation start was demonstrated."""
REPORT_SEED = 300_000
"""First seed of the starts the standard profile reports from, on which no setting was chosen. The regime's
settings (docs/results.md) were chosen on the rates of EVAL_SEED's starts, which the choosing biases upwards:
the bottom burner's oracle gets 0.90 / 1.00 from those and 0.75 / 0.875 from 40 starts no choice was read on
(scripts/experiments/bc_regime.py's held-out starts, from 200 000)."""


@dataclass(frozen=True)
class Profile:
    name: str
    tasks: tuple[str, ...]
    """Tasks, large objects first: they need the fewest pixels per object to be seen."""
    demo_counts: tuple[int, ...]
    seeds: tuple[int, ...]
    """Training seeds per (representation, demonstration count)."""
    steps: int
    """Training steps of every run, except on the tasks of `task_steps`."""
    checkpoints: int
    """Evenly spaced checkpoints evaluated per run (the last is the final one)."""
    rollouts: int
    """Episodes per checkpoint and scene."""
    scenes: tuple[str, ...]
    """`ind` first, then out-of-distribution variants (hodor_sim.scenes)."""
    input_size: int
    """Backbone input size of the offline preset."""
    workers: int
    """Parallel single-threaded processes for training and evaluation."""
    representations: tuple[str, ...] = tuple(REPRESENTATIONS)
    """Names of REPRESENTATIONS trained and evaluated, in their table's order in the report."""
    max_steps: int | None = None
    """Step cap of an evaluation episode; None: the evaluation default (twice the expert's mean length)."""
    layout: str = "fixed"
    """Kitchen layout of the recordings and hence of the evaluations (hodor_sim.furniture): `random` moves the
    furniture in every episode, so that where a handle is can only be seen, not remembered from the joints."""
    layout_range: float = DEFAULT_RANGE
    """Half-width (m) of the random layout's furniture offset in x and y."""
    slot_features: str = "pooled"
    """`PrecomputeConfig.slot_features` of the cache: `masked-crop` keeps everything outside an object's mask
    out of its slot (`hodor diagnose invariance`), `pooled` is the paper's."""
    crop_size: int | None = None
    """Side of the square the backbone sees each masked crop at (`PrecomputeConfig.crop_size`; None: input_size)."""
    task_steps: tuple[tuple[str, int], ...] = ()
    """(task, steps) of the tasks whose runs train for other than `steps`."""
    task_action_spaces: tuple[tuple[str, str], ...] = (("bottom burner", "ee"),)
    """(task, `KitchenConfig.action_space`) of the tasks recorded, trained and evaluated in other than joint
    velocities. The bottom burner's end-effector labels lifted its oracle from 0.75 / 0.875 to 1.00 / 0.95 from 40
    starts no setting was chosen on, two training seeds; the microwave's fell in that space and the hinge
    cabinet's did not change (docs/results.md, the regime)."""
    eval_seed: int = EVAL_SEED
    """First seed of the evaluation starts (episode i starts from eval_seed + i, as `hodor eval --seed`)."""
    eval_envs: int = 4
    """Environments each evaluation steps in lockstep (`hodor eval --num-envs`): one batched encoder and policy
    call per step for all of them. 4 was the fastest of 1, 4 and 8 on 2 CPU cores (README, the kitchen in
    lerobot-eval); more pay off where the backbone's batch is cheap (a GPU)."""

    @property
    def cache_objects(self) -> str | None:
        """`objects` of the cache: every simulator object where a representation reads them all
        (no-task-conditioning), else each task's own (None), which is all the others read."""
        reads_all = any(REPRESENTATIONS[r]["objects"] == "all" and REPRESENTATIONS[r]["levels"] != "none" for r in self.representations)
        return "all" if reads_all else None

    def steps_of(self, task: str) -> int:
        """Training steps of the runs on `task`."""
        return dict(self.task_steps).get(task, self.steps)

    def action_space_of(self, task: str) -> str:
        """The action space `task` is recorded in, hence trained and evaluated in."""
        return dict(self.task_action_spaces).get(task, "joint")

    def checkpoint_steps(self, task: str) -> list[int]:
        """The steps of the checkpoints evaluated per run on `task`, evenly spaced, the last one final."""
        steps = self.steps_of(task)
        return [round(steps * (i + 1) / self.checkpoints) for i in range(self.checkpoints)]

    def runs(self) -> list["Run"]:
        """Every training run of the profile, in its report's order."""
        return [Run(t, r, n, s) for t in self.tasks for n in self.demo_counts for s in self.seeds for r in self.representations]

    def only(self, tasks: tuple[str, ...]) -> "Profile":
        """The profile narrowed to some of its tasks, in its own order: a long profile run a task at a time (each
        run's evals/ kept), whose last run, over every task, reuses the others' evaluations."""
        unknown = [task for task in tasks if task not in self.tasks]
        if unknown or not tasks:
            raise HodorError(f"profile {self.name}: tasks {', '.join(unknown) or 'none'}: choose among {', '.join(self.tasks)}")
        return replace(self, tasks=tuple(t for t in self.tasks if t in tasks))

    def __post_init__(self) -> None:
        unknown = [name for name in self.representations if name not in REPRESENTATIONS]
        if unknown or not self.representations:
            raise HodorError(f"profile {self.name}: representations {', '.join(unknown) or 'none'}: choose among {', '.join(REPRESENTATIONS)}")


ENCODER = {"input_size": 224, "slot_features": "pooled"}
"""The 2-core profiles' cache: MobileNetV2 at 224 px (a quarter of the offline preset's 448), object and part
features pooled from one backbone pass over the frame, as in the paper. The 2-core profiles evaluate in the
training kitchen only: masked crops (`slot_features="masked-crop"`), the mode whose object slots no distractor
reaches (docs/results.md, invariance), cost a backbone pass per slot, 3-4 times the precompute time."""

KITCHEN = {"layout": "random", "layout_range": 0.10}
"""The largest furniture offset (+-10 cm) at which every scripted expert still succeeds 10 times in 10
(docs/results.md, layout): the furthest from where a policy that sees nothing could remember the handles."""

BRACKETS = ("oracle", "state-only")
"""Every 2-core profile's brackets: the policy handed the furniture's offset and the one that sees nothing."""

PROFILES = {
    # Both in the regime of docs/results.md (100 demonstrations, 10 000 steps, hodor train's defaults: chunks of 8
    # with ACT's ensemble, lr 1e-3, no dropout), where the bracket is open on the microwave (the oracle 0.85-0.95,
    # the blind policy 0.25-0.30). The microwave only, HODOR between the two brackets: about 60 minutes on 2 CPU
    # cores (docs/results.md, the quick bench).
    "quick": Profile("quick", tasks=("microwave",), demo_counts=(100,), seeds=(0, 1), steps=10_000, checkpoints=1,
                     rollouts=20, scenes=("ind",), workers=2, representations=("hodor", *BRACKETS), **ENCODER, **KITCHEN),
    # About 8 hours on 2 CPU cores, run a task at a time: the three headline tasks, success against demonstrations,
    # HODOR and the scene vector between the brackets, 2 seeds x 40 starts on which no setting was chosen
    # (REPORT_SEED): 480 paired rollouts per representation pooled, which detect about 0.12 at the design effects
    # measured so far (1.4-2.1). The hinge cabinet trains 20 000 steps: at 10 000 one seed in two of its oracle falls
    # to 0.70 (docs/results.md, the regime).
    "standard": Profile("standard", tasks=("microwave", "hinge cabinet", "bottom burner"), demo_counts=(25, 100),
                        seeds=(0, 1), steps=10_000, task_steps=(("hinge cabinet", 20_000),), checkpoints=1, rollouts=40,
                        eval_seed=REPORT_SEED, scenes=("ind",), workers=2, representations=("hodor", "scene-only", *BRACKETS),
                        **ENCODER, **KITCHEN),
    # The paper's scale, for a machine with many cores or a GPU.
    "full": Profile("full", tasks=("slide cabinet", "microwave", "hinge cabinet", "light switch", "bottom burner"),
                    demo_counts=(5, 10, 25, 40), seeds=(0, 1, 2), steps=5000, checkpoints=5, rollouts=50,
                    scenes=("ind", "kettle-moved", "doors-open", "recolored", "distractors-combined"), input_size=448,
                    workers=max(1, (os.cpu_count() or 2) - 1), slot_features="masked-crop", **KITCHEN),
}


def slug(text: str) -> str:
    return text.replace(" ", "-")


@dataclass(frozen=True)
class Run:
    task: str
    representation: str
    demos: int
    seed: int

    def path(self, out: Path) -> Path:
        return out / "runs" / slug(self.task) / self.representation / f"n{self.demos}-s{self.seed}"

    def eval_path(self, out: Path) -> Path:
        return out / "evals" / slug(self.task) / self.representation / f"n{self.demos}-s{self.seed}.json"


# -- jobs, run in worker processes --------------------------------------------------------------------------

def _single_thread() -> None:
    import torch

    torch.set_num_threads(1)


def train_job(run: Run, cache: str, out: str, profile: Profile) -> float:
    """Train one run to its task's steps (resuming an interrupted one); returns seconds spent."""
    start = time.perf_counter()
    folder = run.path(Path(out))
    last = folder / "checkpoints" / "last" / CONFIG_NAME
    steps = profile.steps_of(run.task)
    if last.is_file() and json.loads(last.read_text())["step"] >= steps:
        return 0.0
    policy_cfg = policy_config(run.representation, run.task, spec_from_cache(open_training_cache(cache)))
    cfg = TrainConfig(
        cache=cache, out=str(folder), steps=steps, seed=run.seed, val_fraction=0.0,
        episodes=tuple(range(run.demos)), save_every=profile.checkpoint_steps(run.task)[0], val_every=steps,
        resume_every=RESUME_EVERY,
        log_every=50, device="cpu", read_workers=0,
    )
    train(cfg, policy_cfg, resume=last.is_file(), overwrite=not last.is_file(), progress=False, log=lambda *_: None)
    return time.perf_counter() - start


def eval_job(run: Run, out: str, profile: Profile) -> float:
    """Evaluate every periodic checkpoint of a run in every scene; writes the run's evaluation JSON."""
    target = run.eval_path(Path(out))
    if target.is_file():
        return 0.0
    start = time.perf_counter()
    folder = run.path(Path(out))
    encoder = None
    results: dict[str, dict] = {}
    for step in profile.checkpoint_steps(run.task):
        # The same cache, so the same encoder, for every checkpoint: the first one's is passed on.
        loaded = load_policy(folder / "checkpoints" / f"step-{step}", encoder=encoder)
        encoder = loaded.encoder
        results[str(step)] = {}
        for scene in profile.scenes:
            result = evaluate(lambda _env: loaded.agent(run.task), loaded.env_config(run.task, scene), profile.rollouts,
                              profile.eval_seed, max_steps=profile.max_steps, num_envs=profile.eval_envs)
            results[str(step)][scene] = result.as_dict()
    write_text_atomic(target, json.dumps({"run": asdict(run), "checkpoints": results}, indent=1))
    return time.perf_counter() - start


def check_starts(path: Path, profile: Profile) -> None:
    """Refuse a run's existing evaluation made from other starts than the profile's (its seed or its count): a
    report pairs every representation's rollouts start by start, and reused evaluations would mix two samples."""
    if not path.is_file():
        return
    for step, scenes in json.loads(path.read_text())["checkpoints"].items():
        for scene, result in scenes.items():
            if (result["seed"], result["episodes"]) != (profile.eval_seed, profile.rollouts):
                raise HodorError(f"{path} was evaluated from {result['episodes']} starts from seed {result['seed']} "
                                 f"(step {step}, {scene}), profile {profile.name} asks for {profile.rollouts} from seed "
                                 f"{profile.eval_seed}: move it out of the bench's evals/ (its run is then evaluated again) "
                                 "or use another `out`")


# -- orchestration ------------------------------------------------------------------------------------------

def prepare_task(task: str, profile: Profile, out: Path, echo) -> tuple[Path, dict[str, float]]:
    """Record the task's demonstrations and precompute its cache (both skipped when done); returns the cache."""
    timings = {}
    data = out / "data" / slug(task)
    if data.exists():
        meta = json.loads((data / SIM_META).read_text())
        recorded = meta.get("layout", "fixed"), meta.get("layout_range", DEFAULT_RANGE)
        if recorded[0] != profile.layout or (profile.layout == "random" and recorded[1] != profile.layout_range):
            raise HodorError(f"{data} was recorded in the {recorded[0]} layout (range {recorded[1]} m), this bench asks for "
                             f"{profile.layout} (range {profile.layout_range} m): use another `out` or the same `layout`")
        space = recorded_action_space(meta)
        if space != profile.action_space_of(task):
            raise HodorError(f"{data} was recorded in the {space} action space, this bench records {task} in "
                             f"{profile.action_space_of(task)}: use another `out`, or move the task's data, cache and runs out of it")
    else:
        start = time.perf_counter()
        summary = record(RecordConfig.for_task(task, max(profile.demo_counts), seed=0, layout=profile.layout,
                                               layout_range=profile.layout_range, action_space=profile.action_space_of(task)), data)
        timings["record"] = time.perf_counter() - start
        echo(f"{task}: recorded {summary.kept} demonstrations in {summary.attempts} attempts ({timings['record']:.0f} s)")
    cache = out / "cache" / f"{slug(task)}.zarr"
    start = time.perf_counter()
    crop = None if profile.crop_size is None else (profile.crop_size, profile.crop_size)
    cfg = resolve_config("offline", {"objects": profile.cache_objects, "input_size": (profile.input_size, profile.input_size),
                                     "slot_features": profile.slot_features, "crop_size": crop})
    summary = run_precompute(str(data), cache, cfg, echo=echo)
    if summary.episodes_done:
        timings["precompute"] = time.perf_counter() - start
        echo(f"{task}: precomputed {summary.frames} frames ({timings['precompute']:.0f} s)")
    return cache, timings


def run_bench(profile: Profile, out: str | Path, echo=print) -> dict:
    """Everything the profile asks for; returns the results (also written to out/results.json)."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timings_path = out / "timings.json"
    timings: dict[str, float] = json.loads(timings_path.read_text()) if timings_path.is_file() else {}

    def add(stage: str, seconds: float) -> None:
        timings[stage] = timings.get(stage, 0.0) + seconds
        timings_path.write_text(json.dumps(timings, indent=1))

    runs = profile.runs()
    for run in runs:
        check_starts(run.eval_path(out), profile)
    # The largest demonstration count trains first: a bench stopped before its end holds the runs where the bracket
    # is widest, whose comparison says the most. (The report reads the evaluations in the profile's order.)
    todo_train = sorted((r for r in runs if not r.eval_path(out).is_file()), key=lambda r: -r.demos)
    caches = {}
    # A task whose every run is evaluated needs neither its recording nor its cache: a bench resumed from its evals/
    # alone (copied to another machine, say) records and encodes only the tasks it still has to run.
    for task in sorted({r.task for r in todo_train}, key=profile.tasks.index):
        caches[task], spent = prepare_task(task, profile, out, echo)
        for stage, seconds in spent.items():
            add(stage, seconds)
    bar = tqdm(total=2 * len(runs), initial=2 * (len(runs) - len(todo_train)), unit="job", desc="bench train+eval", dynamic_ncols=True)
    start = time.perf_counter()
    with ProcessPoolExecutor(profile.workers, mp_context=get_context("spawn"), initializer=_single_thread) as pool:
        # No more jobs in flight than workers, and a run's evaluation before the next run's training: a pool holding
        # every training job at once would evaluate nothing until the last run had trained, and a bench stopped
        # before then would leave no evaluation (the evals/ a later machine resumes from).
        queue = list(todo_train)
        pending: dict = {}
        while queue or pending:
            while queue and len(pending) < profile.workers:
                run = queue.pop(0)
                pending[pool.submit(train_job, run, str(caches[run.task]), str(out), profile)] = ("train", run)
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                kind, run = pending.pop(future)
                seconds = future.result()
                add(kind, seconds)
                bar.update(1)
                if kind == "train":
                    pending[pool.submit(eval_job, run, str(out), profile)] = ("eval", run)
    bar.close()
    add("train+eval wall", time.perf_counter() - start if todo_train else 0.0)

    evals = [json.loads(r.eval_path(out).read_text()) for r in runs]
    start = time.perf_counter()
    results = write_report(profile, evals, out, timings)
    add("report", time.perf_counter() - start)
    return results


def get_profile(name: str) -> Profile:
    if name not in PROFILES:
        raise HodorError(f"unknown profile {name!r}: choose {' or '.join(PROFILES)}")
    return PROFILES[name]
