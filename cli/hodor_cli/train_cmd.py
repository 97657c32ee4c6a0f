"""`hodor train`: behaviour-clone a HODOR policy on a slot-tree cache."""

from pathlib import Path
from typing import Optional

import typer

from hodor_schemas.errors import HodorError

from .base import app, parse_episodes
from .options import ConfigOptions

TRAIN = ConfigOptions("hodor_train.config", "TrainConfig")
POLICY = ConfigOptions("hodor_train.config", "PolicyConfig")

# Options that a resumed run may change; everything else is fixed by the run's config.json.
RESUMABLE = {"cache", "out", "steps", "log_every", "val_every", "save_every", "device", "load", "read_workers", "progress", "resume", "overwrite"}

ARCH = {"width", "layers", "heads", "dropout", "head", "horizon", "n_action_steps", "temporal_ensemble", "temporal_ensemble_coeff",
        "normalization", "box_normalization"}
LOOP = {"steps", "batch_size", "lr", "min_lr_ratio", "warmup_steps", "weight_decay", "grad_clip", "seed", "val_fraction",
        "val_frames", "log_every", "val_every", "save_every", "device", "amp", "load", "read_workers", "ema"}


@app.command("train")
def train(
    ctx: typer.Context,
    cache: Optional[str] = TRAIN("cache", "--cache", default=None, extra_help="With --resume: defaults to the run's."),
    out: Path = TRAIN("out", "--out", extra_help="Holds metrics.jsonl, tb/, config.json, checkpoints/{last,step-N}/."),
    steps: int = TRAIN("steps", extra_help=(
        "The cosine decay is stretched to the new total (the rate goes up to the longer schedule's value at the current "
        "step) and warm-up is not repeated.")),
    batch_size: int = TRAIN("batch_size"),
    lr: float = TRAIN("lr"),
    min_lr_ratio: float = TRAIN("min_lr_ratio"),
    warmup_steps: int = TRAIN("warmup_steps"),
    weight_decay: float = TRAIN("weight_decay"),
    grad_clip: float = TRAIN("grad_clip"),
    seed: int = TRAIN("seed"),
    val_fraction: float = TRAIN("val_fraction"),
    val_frames: int = TRAIN("val_frames"),
    log_every: int = TRAIN("log_every"),
    val_every: int = TRAIN("val_every"),
    save_every: int = TRAIN("save_every"),
    device: str = TRAIN("device"),
    amp: bool = TRAIN("amp", "--amp/--no-amp"),
    load: str = TRAIN("load"),
    read_workers: int = TRAIN("read_workers"),
    ema: bool = TRAIN("ema", "--ema/--no-ema"),
    levels: str = typer.Option("scene,objects,parts", help="Levels fed to the policy: scene (the DINOv2-CLS baseline), scene,objects (no parts), scene,objects,parts, dense (the patch grid, when the cache stores it), or none (no camera: the state-only baseline, for a cache with state)."),
    camera_levels: Optional[list[str]] = typer.Option(None, "--camera-levels", help="CAMERA=LEVELS for one camera, for example wrist=scene (wrist=none leaves it out); repeatable. Other cameras use --levels."),
    cameras: Optional[str] = typer.Option(None, help="Comma-separated cameras to use (full keys or their last part); default all."),
    state: bool = typer.Option(True, "--state/--no-state", help="Feed the proprioceptive state as a token, when the cache has one."),
    privileged: bool = typer.Option(False, "--privileged/--no-privileged", help="Also feed the cache's privileged state (a simulator recording's furniture offset) as a token: the oracle, the bracket above every representation; `hodor eval` hands it the episode's offset."),
    objects: Optional[str] = typer.Option(None, help="Comma-separated entities of the cache whose object and part slots the policy reads (default all): e.g. the task's object from a cache of every object."),
    episodes: Optional[str] = TRAIN("episodes", default=None, extra_help=(
        "Given like 0-4 or 0,2,5-7: learning curves over the number of demonstrations from one cache.")),
    head: str = POLICY("head"),
    hidden: Optional[str] = POLICY("head_hidden", "--hidden", default=None, extra_help=(
        "Comma-separated, for example 512,256,128 (concat's) or 1024,1024 (cls's).")),
    width: int = POLICY("width"),
    layers: int = POLICY("layers"),
    heads: int = POLICY("heads", help="Attention heads."),
    dropout: float = POLICY("dropout"),
    horizon: int = POLICY("horizon"),
    n_action_steps: int = POLICY("n_action_steps"),
    temporal_ensemble: bool = POLICY("temporal_ensemble", "--temporal-ensemble/--no-temporal-ensemble"),
    temporal_ensemble_coeff: float = POLICY("temporal_ensemble_coeff"),
    normalization: str = POLICY("normalization"),
    box_normalization: bool = POLICY("box_normalization", "--box-normalization/--no-box-normalization"),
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
            objects=tuple(o.strip() for o in objects.split(",") if o.strip()) if objects else (), use_privileged=privileged,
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
