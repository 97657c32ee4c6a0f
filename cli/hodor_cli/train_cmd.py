"""`hodor train`: behaviour-clone a HODOR policy on a slot-tree cache."""

from pathlib import Path
from typing import Optional

import typer

from hodor_schemas.errors import HodorError

from .base import app, parse_episodes

# Options that a resumed run may change; everything else is fixed by the run's config.json.
RESUMABLE = {"cache", "out", "steps", "log_every", "val_every", "save_every", "device", "load", "read_workers", "progress", "resume", "overwrite"}

ARCH = {"width", "layers", "heads", "dropout", "head", "horizon", "n_action_steps", "normalization"}
LOOP = {"steps", "batch_size", "lr", "min_lr_ratio", "warmup_steps", "weight_decay", "grad_clip", "seed", "val_fraction",
        "val_frames", "log_every", "val_every", "save_every", "device", "amp", "load", "read_workers"}


@app.command("train")
def train(
    ctx: typer.Context,
    cache: Optional[Path] = typer.Option(None, "--cache", help="Slot-tree cache made by `hodor precompute` (with --resume: defaults to the run's)."),
    out: Path = typer.Option(..., "--out", help="Run folder: metrics.jsonl, tb/, config.json, checkpoints/{last,step-N}/."),
    steps: int = typer.Option(10_000, help="Total optimisation steps. With --resume, a larger value extends the run: the cosine decay is stretched to the new total (the rate goes up to the longer schedule's value at the current step) and warm-up is not repeated."),
    batch_size: int = typer.Option(64, help="Frames per batch."),
    lr: float = typer.Option(3e-4, help="Peak AdamW learning rate."),
    min_lr_ratio: float = typer.Option(0.1, help="The cosine decay ends at lr x this."),
    warmup_steps: int = typer.Option(-1, help="Linear warm-up steps; -1 means 5% of --steps."),
    weight_decay: float = typer.Option(0.01, help="AdamW weight decay on linear-layer weights."),
    grad_clip: float = typer.Option(1.0, help="Clip the gradient norm to this; 0 disables clipping."),
    seed: int = typer.Option(0, help="Seed of Python, NumPy, torch, the episode split and the data order."),
    val_fraction: float = typer.Option(0.1, help="Fraction of episodes held out for validation."),
    val_frames: int = typer.Option(4096, help="At most this many validation frames, evenly spaced."),
    log_every: int = typer.Option(10, help="Steps between rows of metrics.jsonl."),
    val_every: int = typer.Option(500, help="Steps between validations (and the last step)."),
    save_every: int = typer.Option(1000, help="Steps between checkpoints/step-N/ (and the last step)."),
    device: str = typer.Option("auto", help="auto, cpu, cuda or cuda:N."),
    amp: bool = typer.Option(True, "--amp/--no-amp", help="bfloat16 mixed precision on CUDA (ignored on the CPU)."),
    load: str = typer.Option("auto", help="memory: read the cache into memory; stream: read it by blocks; auto: memory when it fits."),
    read_workers: int = typer.Option(-1, help="Processes that read the cache; 0 reads in this process; -1: one per core beyond two, at most 8."),
    levels: str = typer.Option("scene,objects,parts", help="Levels fed to the policy: scene (the DINOv2-CLS baseline), scene,objects (no parts), scene,objects,parts, or dense (the patch grid, when the cache stores it)."),
    camera_levels: Optional[list[str]] = typer.Option(None, "--camera-levels", help="CAMERA=LEVELS for one camera, for example wrist=scene; repeatable. Other cameras use --levels."),
    cameras: Optional[str] = typer.Option(None, help="Comma-separated cameras to use (full keys or their last part); default all."),
    state: bool = typer.Option(True, "--state/--no-state", help="Feed the proprioceptive state as a token, when the cache has one."),
    objects: Optional[str] = typer.Option(None, help="Comma-separated entities of the cache whose object and part slots the policy reads (default all): e.g. the task's object from a cache of every object."),
    episodes: Optional[str] = typer.Option(None, help="Dataset episodes to train and validate on, like 0-4 (default all): learning curves over the number of demonstrations from one cache."),
    head: str = typer.Option("concat", help="concat: MLP over all output tokens (paper, simulation); cls: MLP over the CLS output (paper, real robot)."),
    hidden: Optional[str] = typer.Option(None, help="Comma-separated hidden widths of the head; default 512,256,128 for concat, 1024,1024 for cls."),
    width: int = typer.Option(256, help="Token width."),
    layers: int = typer.Option(1, help="Self-attention layers."),
    heads: int = typer.Option(8, help="Attention heads."),
    dropout: float = typer.Option(0.1, help="Dropout in the attention encoder."),
    horizon: int = typer.Option(1, help="Actions predicted per step (action chunking)."),
    n_action_steps: int = typer.Option(0, help="Predicted actions executed by select_action before predicting again; 0 means --horizon."),
    normalization: str = typer.Option("mean_std", help="Action and state normalisation: mean_std or min_max."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out where it stopped (optimizer, schedule, RNG and data order included)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Delete the run in --out and start again."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Behaviour-clone a HODOR policy on a slot-tree cache; checkpoints go to --out."""
    import sys

    from hodor_schemas import spec_from_cache
    from hodor_train.config import TrainConfig, policy_config_for_cache
    from hodor_train.data import open_training_cache
    from hodor_train.train import load_run
    from hodor_train.train import train as run_training

    # Compared by name: typer may bring its own copy of click, with its own ParameterSource enum.
    given = {name for name in ctx.params if getattr(ctx.get_parameter_source(name), "name", None) == "COMMANDLINE"}
    values = ctx.params
    if resume:
        fixed = sorted(given - RESUMABLE)
        if fixed:
            raise HodorError(f"--{fixed[0].replace('_', '-')} cannot change when resuming: it is fixed by {out}/config.json")
        cfg, policy_cfg = load_run(out)
        changes = {name: values[name] for name in given & LOOP}
        if cache is not None:
            changes["cache"] = str(cache)
        cfg = TrainConfig.from_dict({**cfg.to_dict(), **changes, "out": str(out)})
    else:
        if cache is None:
            raise HodorError("--cache is required to start a run (make one with `hodor precompute`)")
        root = open_training_cache(cache)
        policy_cfg = policy_config_for_cache(
            spec_from_cache(root), levels=levels, camera_levels=_camera_levels(camera_levels or []),
            cameras=tuple(c.strip() for c in cameras.split(",") if c.strip()) if cameras else (), use_state=state,
            objects=tuple(o.strip() for o in objects.split(",") if o.strip()) if objects else (),
            head_hidden=_widths(hidden) if hidden else (), **{name: values[name] for name in ARCH},
        )
        cfg = TrainConfig(cache=str(cache), out=str(out), episodes=tuple(parse_episodes(episodes) or ()),
                          **{name: values[name] for name in LOOP})
    run_training(cfg, policy_cfg, resume=resume, overwrite=overwrite, progress=progress, command=sys.argv)


def _camera_levels(items: list[str]) -> dict[str, str]:
    pairs = {}
    for item in items:
        camera, sep, levels = item.partition("=")
        if not sep or not camera or not levels:
            raise HodorError(f"--camera-levels {item!r}: expected CAMERA=LEVELS, for example wrist=scene")
        pairs[camera] = levels
    return pairs


def _widths(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(w) for w in text.split(","))
    except ValueError:
        raise HodorError(f"--hidden {text!r}: expected comma-separated integers, for example 512,256,128") from None
