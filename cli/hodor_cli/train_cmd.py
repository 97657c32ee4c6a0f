"""`hodor train`: behaviour-clone a HODOR policy on a slot-tree cache."""

import typer

from hodor_schemas.errors import HodorError
from hodor_train.config import InputsConfig, PolicyConfig, TrainConfig

from .base import app
from .options import SettingValues, setting_options

RESUMABLE = {"cache", "out", "steps", "log_every", "val_every", "save_every", "resume_every", "device", "load", "read_workers"}
"""The settings a resumed run may change; every other one is fixed by the run's config.json."""


@app.command("train")
@setting_options(TrainConfig, InputsConfig, PolicyConfig, optional=frozenset({"cache"}))  # a resumed run has its own
def train(
    settings: SettingValues,
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out where it stopped (optimizer, schedule, RNG and data order included)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Delete the run in --out and start again."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Behaviour-clone a HODOR policy on a slot-tree cache; checkpoints go to --out."""
    import sys

    from hodor_schemas import spec_from_cache
    from hodor_train.config import policy_config_for_cache
    from hodor_train.data import open_training_cache
    from hodor_train.train import load_run
    from hodor_train.train import train as run_training

    out, cache = settings["out"], settings["cache"]
    if resume:
        fixed = sorted(settings.given - RESUMABLE)
        if fixed:
            raise HodorError(f"--{fixed[0].replace('_', '-')} cannot change when resuming: it is fixed by {out}/config.json")
        cfg, policy_cfg = load_run(out)
        changes = {name: settings[name] for name in settings.given & set(settings.of(TrainConfig))}
        cfg = TrainConfig.from_dict({**cfg.to_dict(), **changes, "out": str(out)})
    else:
        if cache is None:
            raise HodorError("--cache is required to start a run (make one with `hodor precompute`)")
        cfg = TrainConfig(**settings.of(TrainConfig))  # the settings are checked before the cache is opened
        policy_cfg = policy_config_for_cache(spec_from_cache(open_training_cache(cache)), InputsConfig(**settings.of(InputsConfig)),
                                             **settings.of(PolicyConfig))
    run_training(cfg, policy_cfg, resume=resume, overwrite=overwrite, progress=progress, command=sys.argv)
