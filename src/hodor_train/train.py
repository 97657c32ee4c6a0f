"""The training loop of `hodor train`: run folder, seeding, AdamW with warm-up and cosine decay, the moving
average of the weights (hodor_train.ema), logging, validation against the mean-action baseline, checkpoints, and
exact resume; data-parallel under torchrun (hodor_train.distributed).
"""

from __future__ import annotations

import contextlib
import json
import math
import random
import shutil
import signal
import threading
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch
import zarr

from hodor_schemas import CacheSpec, EncoderRecord, HodorError, locate, spec_from_cache, to_jsonable
from hodor_schemas.files import replace_dir, settle_dir, write_json_atomic

from .batch import batch_to
from .checkpoint import (CONFIG_NAME, MODEL_NAME, TRAINING_STATE, load_training_state, load_weights, save_training_state,
                         training_weights)
from .config import PolicyConfig, TrainConfig
from .data import CacheData, box_stats, normalization_stats, open_training_cache
from .distributed import (Ranks, all_sum, barrier, check_batch_size, data_parallel, device_for, dropout_seed, process_group,
                          ranks_from_env, run_on_main, share_of_targets)
from .ema import EMA
from .policy import SlotTreePolicy, box_norm_key, masked_mse

def lr_at(step: int, cfg: TrainConfig) -> float:
    """Learning rate of (1-based) `step`: linear warm-up, then cosine decay to lr x min_lr_ratio at cfg.steps.

    The schedule depends only on the step and on the config, so a resumed run follows it exactly. A run
    extended with a larger --steps follows the longer schedule from where it stopped: the rate goes up to the
    longer cosine's value at that step and decays to the minimum at the new end; warm-up is not repeated.
    """
    if step <= cfg.warmup_steps:
        return cfg.lr * step / cfg.warmup_steps
    progress = min(1.0, (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps))
    low = cfg.lr * cfg.min_lr_ratio
    return low + 0.5 * (cfg.lr - low) * (1 + math.cos(math.pi * progress))


ADAM_BETAS = (0.9, 0.95)


def param_groups(policy: SlotTreePolicy, weight_decay: float) -> list[dict[str, Any]]:
    """The optimizer's parameter groups: weight decay on linear-layer weights only (as nanoGPT: not on biases,
    norms, embeddings)."""
    decay = {id(m.weight) for m in policy.modules() if isinstance(m, torch.nn.Linear)}
    params = list(policy.parameters())
    return [
        {"params": [p for p in params if id(p) in decay], "weight_decay": weight_decay},
        {"params": [p for p in params if id(p) not in decay], "weight_decay": 0.0},
    ]


def make_optimizer(policy: SlotTreePolicy, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW over `param_groups`."""
    return torch.optim.AdamW(param_groups(policy, cfg.weight_decay), lr=cfg.lr, betas=ADAM_BETAS)


def policy_for_cache(policy_cfg: PolicyConfig, root: zarr.Group, episodes: tuple[int, ...] = ()) -> SlotTreePolicy:
    """A new policy whose normalisers hold the statistics of the cache's `episodes` (all when empty)."""
    policy = SlotTreePolicy(policy_cfg)
    set_cache_stats(policy, root, episodes)
    return policy


def set_cache_stats(policy: SlotTreePolicy, root: zarr.Group, episodes: tuple[int, ...] = ()) -> None:
    """Set the policy's normalisers to the statistics of the cache's `episodes` (all when empty), leaving every
    weight as it is: a policy fine-tuned on another dataset normalises with that dataset's statistics."""
    cfg = policy.config
    stats = normalization_stats(root, episodes)
    policy.action_norm.set_stats(stats["action"], cfg.normalization)
    if policy.state_norm is not None:
        policy.state_norm.set_stats(stats["state"], cfg.normalization)
    if policy.privileged_norm is not None:
        policy.privileged_norm.set_stats(stats["privileged"], cfg.normalization)
    if cfg.box_normalization:
        for (camera, level), values in box_stats(root, cfg, episodes).items():
            policy.box_norm[box_norm_key(camera, level)].set_stats(values, "mean_std")


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def provenance(root: zarr.Group, cache: str) -> dict[str, Any]:
    """What a checkpoint records about its cache: the encoder settings and models, and whether it is a result."""
    record = EncoderRecord.from_dict(root.attrs)
    return {
        "for_results": record.for_results,
        "not_a_result": None if record.for_results else (
            f"trained from a cache made with the {record.preset!r} preset, which is for plumbing and smoke tests only: never report it"
        ),
        "encoder": record.to_dict(),  # so that evaluation rebuilds the exact encoder
        "cache": {"path": locate(cache).absolute, "spec": to_jsonable(spec_from_cache(root))},
    }


def load_run(out: str | Path) -> tuple[TrainConfig, PolicyConfig]:
    """The resolved configs a run was started with (from RUN/config.json)."""
    path = Path(out) / CONFIG_NAME
    if not path.is_file():
        raise HodorError(f"{out} is not a hodor train run folder (no {CONFIG_NAME}): nothing to resume")
    saved = json.loads(path.read_text())
    return TrainConfig.from_dict(saved["train"]), PolicyConfig.from_dict(saved["policy"])


def _is_run_folder(out: Path) -> bool:
    return (out / CONFIG_NAME).is_file() or (out / "metrics.jsonl").is_file() or (out / "checkpoints").is_dir()


def _prepare_run_folder(out: Path, resume: bool, overwrite: bool) -> None:
    if resume and overwrite:
        raise HodorError("`resume` and `overwrite` exclude each other: `resume` continues the run, `overwrite` deletes it")
    exists = out.exists() and any(out.iterdir())
    if resume:
        settle_dir(out / "checkpoints" / "last")  # a save killed between its renames
        if not (out / "checkpoints" / "last" / MODEL_NAME).is_file():
            raise HodorError(f"{out} has no checkpoints/last/ to resume from: start the run again with `overwrite`")
        return
    if exists and not overwrite:
        raise HodorError(f"run folder {out} already exists: pass `resume` to continue it or `overwrite` to start again")
    if exists:
        if not _is_run_folder(out):
            raise HodorError(f"{out} is not empty and not a hodor run folder: `overwrite` only replaces run folders; choose another `out`")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)


@contextlib.contextmanager
def _deferred_interrupt(enabled: bool = True) -> Iterator[threading.Event]:
    """Turn the first Ctrl-C into a flag the loop checks between steps (so it can save a consistent
    checkpoint); a second Ctrl-C interrupts at once. Not `enabled`: the flag is never set."""
    flag = threading.Event()
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum: int, frame: Any) -> None:
        if flag.is_set():
            raise KeyboardInterrupt
        flag.set()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


class _Progress:
    """A rich progress bar with loss and steps per second, or nothing."""

    def __init__(self, enabled: bool, total: int, start: int) -> None:
        self.bar = None
        if enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self.bar = Progress(TextColumn("train"), BarColumn(), MofNCompleteColumn(), TextColumn("loss {task.fields[loss]}"),
                                TextColumn("{task.fields[rate]} steps/s"), TimeRemainingColumn())
            self.task = self.bar.add_task("train", total=total, completed=start, loss="-", rate="-")

    def __enter__(self) -> "_Progress":
        if self.bar:
            self.bar.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.bar:
            self.bar.stop()

    def update(self, step: int, row: dict[str, Any] | None = None) -> None:
        if self.bar:
            fields = {"loss": f"{row['loss']:.4f}", "rate": f"{row['steps_per_s']:.1f}"} if row else {}
            self.bar.update(self.task, completed=step, **fields)


@torch.no_grad()
def validate(models: dict[str, SlotTreePolicy], data: CacheData, device: torch.device,
             amp: contextlib.AbstractContextManager, ranks: Ranks = Ranks()) -> dict[str, float]:
    """The validation loss of each of `models` (metric name -> policy, all with the same normalisation), in one
    pass over the validation frames, and next to them the loss of always predicting the training mean action.
    Under torchrun each rank scores its validation batches and the sums are added up over the ranks."""
    if not len(data.val_rows):
        return {}
    modes = {name: policy.training for name, policy in models.items()}
    for policy in models.values():
        policy.eval()
    norm = next(iter(models.values())).action_norm
    mean = norm(data.train_action_mean().to(device))  # (A,) normalised
    totals = dict.fromkeys(models, 0.0)
    baseline = weight = 0.0
    for batch in data.val_batches():
        batch = batch_to(batch, device)
        target, pad = norm(batch["action"].float()), batch["action_is_pad"]
        n = float((~pad).sum())
        for name, policy in models.items():
            with amp:
                pred = policy.predict(batch).float()  # (B, H, A)
            totals[name] += float(masked_mse(pred, target, pad)) * n
        baseline += float(masked_mse(mean.expand_as(target), target, pad)) * n
        weight += n
    for name, policy in models.items():
        policy.train(modes[name])
    *sums, baseline, weight = all_sum(ranks, [*totals.values(), baseline, weight], device)
    totals = dict(zip(totals, sums))
    return {**{name: total / weight for name, total in totals.items()}, "val_mean_action_loss": baseline / weight}


def _save(out: Path, step: int, policy: SlotTreePolicy, raw: SlotTreePolicy | None, optimizer: torch.optim.Optimizer,
          metadata: dict[str, Any], loop: dict[str, Any], keep_step: bool) -> None:
    """Write checkpoints/last/ (with training_state/) and, when keep_step, checkpoints/step-N/ (without), with
    `policy`'s weights; `raw`, the weights training continues from where they are not `policy`'s, goes to
    training_state/."""
    folder = out / "checkpoints"
    tmp = folder / ".last.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    policy.save_pretrained(tmp, {**metadata, "step": step})
    if keep_step:
        step_tmp = folder / f".step-{step}.tmp"
        shutil.rmtree(step_tmp, ignore_errors=True)
        shutil.copytree(tmp, step_tmp)
        replace_dir(step_tmp, folder / f"step-{step}")
    save_training_state(tmp / TRAINING_STATE, step, optimizer, loop, raw)
    replace_dir(tmp, folder / "last")


def _write_row(out: Path, writer: Any, row: dict[str, Any]) -> None:
    """One row of metrics.jsonl, and its scalars in TensorBoard (train/loss, val/loss, ...)."""
    with open(out / "metrics.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")
    for key, value in row.items():
        if key != "step":
            writer.add_scalar(f"val/{key[4:]}" if key.startswith("val_") else f"train/{key}", value, row["step"])


def _truncate_metrics(out: Path, step: int) -> None:
    """Drop metric rows logged after `step` (a run interrupted after its last checkpoint)."""
    path = out / "metrics.jsonl"
    if path.is_file():
        rows = [line for line in path.read_text().splitlines() if line and json.loads(line)["step"] <= step]
        path.write_text("".join(r + "\n" for r in rows))


def _check_resume(out: Path, cfg: TrainConfig, meta: dict[str, Any]) -> dict[str, Any]:
    """The run config of the run in `out`, which --resume continues: refused for another cache, a run that
    already reached cfg.steps, or fewer steps than the run was planned for."""
    saved = json.loads((out / CONFIG_NAME).read_text())
    # As specs, not as JSON: a run saved before a CacheSpec field existed holds its default.
    if CacheSpec.from_dict(saved["cache"]["spec"]) != CacheSpec.from_dict(meta["cache"]["spec"]) or saved["encoder"]["config"] != meta["encoder"]["config"]:
        raise HodorError(f"cache {cfg.cache} is not the cache run {out} was trained on: pass `cache` {saved['cache']['path']}")
    done = json.loads((out / "checkpoints" / "last" / CONFIG_NAME).read_text())["step"]
    if done >= cfg.steps:
        raise HodorError(f"run {out} already reached step {done}: pass a larger `steps` to extend it")
    planned = saved["train"]["steps"]
    if cfg.steps < planned:
        # The learning rate follows a schedule over the planned steps: a smaller total would silently cut it short.
        raise HodorError(f"run {out} was planned for {planned} steps: resume it with `steps` {planned}, or a larger `steps` to extend it")
    return saved


def train(cfg: TrainConfig, policy_cfg: PolicyConfig, *, resume: bool = False, overwrite: bool = False,
          progress: bool = True, command: list[str] | None = None, log: Any = print) -> Path:
    """Train (or, with resume, continue training) a policy; returns the run folder.

    On the CPU the same config gives the same weights, and a run resumed with the same total steps gives the
    weights of an uninterrupted one. `log` receives one-line status messages.

    Launched by torchrun with several processes, this is data-parallel training (hodor_train.distributed): the
    same global batches (cfg.batch_size frames, split over the processes), the same checkpoint files, written
    by rank 0 alone, which also alone logs and shows progress.
    """
    ranks = ranks_from_env()
    check_batch_size(cfg.batch_size, ranks)
    device = device_for(cfg.device, ranks)
    with process_group(ranks, device), _removed_if_left_empty(Path(cfg.out)):
        return _train(cfg, policy_cfg, ranks, device, resume=resume, overwrite=overwrite, progress=progress and ranks.is_main,
                      command=command, log=log if ranks.is_main else lambda message: None)


@contextlib.contextmanager
def _removed_if_left_empty(out: Path) -> Iterator[None]:
    """A run folder this call creates and that an error leaves empty (bad --episodes, a cache that cannot be
    read) is removed again: a failed start leaves nothing behind. A folder that existed is never touched."""
    existed = out.exists()
    try:
        yield
    except BaseException:
        if not existed and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        raise


def _train(cfg: TrainConfig, policy_cfg: PolicyConfig, ranks: Ranks, device: torch.device, *, resume: bool, overwrite: bool,
           progress: bool, command: list[str] | None, log: Any) -> Path:
    out = Path(cfg.out)
    root = open_training_cache(cfg.cache)
    meta = provenance(root, cfg.cache)
    last = out / "checkpoints" / "last"

    def prepare() -> dict[str, Any] | None:
        _prepare_run_folder(out, resume, overwrite)
        return _check_resume(out, cfg, meta) if resume else None

    saved = run_on_main(ranks, prepare)  # the other ranks wait, and stop with rank 0's error
    amp = torch.autocast(device.type, dtype=torch.bfloat16, enabled=cfg.amp and device.type == "cuda")

    seed_everything(cfg.seed)
    policy = policy_for_cache(policy_cfg, root, cfg.episodes)
    policy.to(device).train()
    optimizer = make_optimizer(policy, cfg)
    if resume:
        load_weights(policy, training_weights(last))
    model = data_parallel(policy, ranks, device)  # trains `policy`'s weights, synchronised over the ranks
    ema = EMA(policy, cfg.ema_power, cfg.ema_max_decay) if cfg.ema else None
    if ema and resume:
        load_weights(ema.model, last / MODEL_NAME)  # equal to the raw weights in a checkpoint older than the EMA
    evaluated = ema.model if ema else policy  # what checkpoints hold and val_loss scores
    data = CacheData(root, policy_cfg, cfg, ranks)  # closed in the `finally` below
    log(f"cache {cfg.cache}: {len(data.train_episodes)} training and {len(data.val_episodes)} validation episodes, "
        f"{data.bytes / 2**20:.0f} MiB of slots {'in memory' if data.in_memory else 'streamed'}; device {device}"
        + (f", {ranks.world_size} processes of {cfg.batch_size // ranks.world_size} frames per batch" if ranks.parallel else ""))

    step, loss_sum, loss_count = 0, 0.0, 0
    episodes = root["episodes/index"][:]
    split = {"train": episodes[data.train_episodes].tolist(), "val": episodes[data.val_episodes].tolist()}
    run_config = {"train": cfg.to_dict(), "policy": policy_cfg.to_dict(), **meta, "episodes": split, "command": command,
                  "processes": ranks.world_size}
    if resume:
        step, loop = load_training_state(last / TRAINING_STATE, optimizer)
        # The saved loss sum is the global one: rank 0 carries it on, the others start from nothing.
        loss_sum, loss_count = loop["loss_sum"] if ranks.is_main else 0.0, loop["loss_count"]
        planned = saved["train"]["steps"] if saved else cfg.steps  # the run config is read by rank 0, which alone logs
        log(f"resuming {out} at step {step} of {cfg.steps}"
            + (f" (extended from {planned}: the learning-rate schedule now runs to step {cfg.steps})" if cfg.steps != planned else ""))
    writer = None
    if ranks.is_main:
        if resume:
            _truncate_metrics(out, step)
            run_config["resumed"] = [*saved.get("resumed", []), {"from_step": step, "steps": cfg.steps, "command": command,
                                                                  "processes": ranks.world_size}]
            run_config["command"], run_config["processes"] = saved.get("command"), saved.get("processes", 1)
        write_json_atomic(out / CONFIG_NAME, run_config)
        if not meta["for_results"]:
            (out / "NOT_A_RESULT.txt").write_text(meta["not_a_result"] + "\n")
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out / "tb"), purge_step=step + 1 if resume else None)
    if not meta["for_results"]:
        log(f"warning: this run is not a result: {meta['not_a_result']}")
    metadata = {**meta, "train": cfg.to_dict()}

    previous_determinism = (torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled())
    if device.type == "cpu":  # cheap on the CPU; on CUDA it would need a cuBLAS workspace setting and cost speed
        torch.use_deterministic_algorithms(True, warn_only=True)
    # The loss since the last metrics row is summed on the device (no sync per step) and saved with checkpoints.
    # Under torchrun each rank sums its share of every step's global loss; rows and checkpoints take the total.
    loss_sum = torch.tensor(loss_sum, device=device, dtype=torch.float64)
    # The first step whose gradient norm was not finite (0: none), kept on the device and read only where a row is
    # logged or a checkpoint saved, so that no weights a non-finite loss touched are ever saved. Under torchrun
    # the gradients, hence their norm, are the same on every rank, and every rank stops at the same step.
    diverged = torch.zeros((), dtype=torch.long, device=device)
    saved_step = step if resume else None
    window_start, window_steps = time.perf_counter(), 0
    # Ctrl-C is deferred to the end of the step in one process only: torchrun stops its processes itself (with
    # SIGTERM), and ranks that stopped at different steps would wait for each other's gradients forever.
    try:
        with (data.train_batches(step) as batches, _Progress(progress, cfg.steps, step) as bar,
              _deferred_interrupt(enabled=not ranks.parallel) as interrupted):
            while step < cfg.steps:
                batch = batch_to(next(batches), device)
                lr = lr_at(step + 1, cfg)
                for group in optimizer.param_groups:
                    group["lr"] = lr
                if ranks.parallel:
                    torch.manual_seed(dropout_seed(cfg.seed, ranks, step + 1))
                with amp:
                    loss, info = model(batch)
                share = share_of_targets(ranks, batch["action_is_pad"])
                optimizer.zero_grad(set_to_none=True)
                (loss * share * ranks.world_size if ranks.parallel else loss).backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip if cfg.grad_clip else math.inf)
                diverged = torch.where((diverged == 0) & ~torch.isfinite(grad_norm), step + 1, diverged)
                optimizer.step()
                step += 1
                if ema:
                    ema.update(policy, step)
                loss_sum += info["loss"] * share
                loss_count += 1
                window_steps += 1

                is_val = step % cfg.val_every == 0 or step == cfg.steps
                is_kept = step % cfg.save_every == 0 or step == cfg.steps
                is_save = is_kept or interrupted.is_set() or (cfg.resume_every > 0 and step % cfg.resume_every == 0)
                row = None
                is_row = step == 1 or step % cfg.log_every == 0 or is_val
                if (is_row or is_save) and int(diverged):
                    kept = f"checkpoints/last is step {saved_step}" if saved_step is not None else "no checkpoint was saved"
                    raise HodorError(f"the training loss is not finite from step {int(diverged)} (NaN or inf): {kept}; "
                                     "check the cache's actions and state (`hodor inspect-cache`) or lower `lr`")
                if is_row:
                    elapsed = time.perf_counter() - window_start
                    row = {"step": step, "loss": all_sum(ranks, [float(loss_sum)], device)[0] / loss_count, "lr": lr,
                           "grad_norm": float(grad_norm), "steps_per_s": window_steps / max(elapsed, 1e-9)}
                    if ema:
                        row["ema_decay"] = ema.decay(step)
                    if is_val:
                        row.update(validate({"val_loss": evaluated, **({"val_raw_loss": policy} if ema else {})}, data, device, amp, ranks))
                    if writer:
                        _write_row(out, writer, row)
                    loss_sum.zero_()
                    loss_count, window_start, window_steps = 0, time.perf_counter(), 0
                elif is_save and ranks.parallel:  # the checkpoint carries the total over ranks of the unlogged loss
                    total = all_sum(ranks, [float(loss_sum)], device)[0]
                    loss_sum.fill_(total if ranks.is_main else 0.0)
                bar.update(step, row)
                if is_save and ranks.is_main:
                    _save(out, step, evaluated, policy if ema else None, optimizer, metadata,
                          {"loss_sum": float(loss_sum), "loss_count": loss_count}, keep_step=is_kept)
                if is_save:
                    saved_step = step
                if interrupted.is_set():
                    log(f"interrupted at step {step}: continue with `hodor train --out {out} --resume`")
                    raise KeyboardInterrupt
    finally:
        if writer:
            writer.close()
        data.close()
        torch.use_deterministic_algorithms(previous_determinism[0], warn_only=previous_determinism[1])
    barrier(ranks)  # so that on every rank, the run's files are complete when train returns
    if ranks.is_main:
        final = json.loads((out / "metrics.jsonl").read_text().splitlines()[-1])
        summary = ", ".join(f"{k} {final[k]:.4f}" for k in ("loss", "val_loss", "val_raw_loss", "val_mean_action_loss") if k in final)
        log(f"step {step}: {summary}; checkpoint {last}")
    return out
