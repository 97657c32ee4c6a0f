"""`hodor diagnose ...`: diagnostics of the encoder (how far distractors reach the slots, how well objects are tracked,
how well the slots locate the furniture)."""

import json
from pathlib import Path
from typing import Optional

import typer

from hodor_pre.precompute_config import PrecomputeConfig
from hodor_schemas.devices import resolve_device

from .base import app, parse_episodes
from .options import SettingValues, setting_options
from .precompute_cmd import precompute_config, preset_note

diagnose_app = typer.Typer(help="Diagnostics of the slot encoder.", no_args_is_help=True)
app.add_typer(diagnose_app, name="diagnose")

ENCODER = frozenset({"backbone", "input_size", "slot_features", "crop_size"})
"""The precompute settings of the encoder the invariance diagnostic takes; the offline preset gives the others. The
tracker's diagnostic takes the first two (its tracker settings are its own `--setting`)."""


def _show(text: str, report, out: Optional[Path]) -> None:
    """Print a diagnostic's report and, with --out, write it (a dataclass) as JSON."""
    from dataclasses import asdict

    typer.echo(text)
    if out is not None:
        out.write_text(json.dumps(asdict(report), indent=2))
        typer.echo(f"report written to {out}")


@diagnose_app.command("invariance")
@setting_options(PrecomputeConfig, only=ENCODER, preset_note=preset_note)
def invariance_cmd(
    settings: SettingValues,
    task: str = typer.Option(..., help="microwave, slide cabinet, hinge cabinet, light switch or bottom burner."),
    starts: int = typer.Option(3, help="Seeded expert episodes whose states are rendered (seeds seed, seed + 1, ...)."),
    frames: int = typer.Option(10, help="States per episode, evenly spaced from its first to its last."),
    seed: int = typer.Option(0, help="Seed of the first expert episode."),
    dataset: Optional[str] = typer.Option(None, help="A hodor sim record recording whose stored states are used instead of expert runs."),
    episodes: Optional[str] = typer.Option(None, help="With --dataset: episodes like 0,2,5-7 (default: all)."),
    scenes: Optional[str] = typer.Option(None, help="Comma-separated OoD scenes (default: all of them)."),
    image_size: int = typer.Option(224, help="Square camera frames of the expert's states, pixels (a recording keeps its own)."),
    preset: str = typer.Option("offline", help="Precompute preset of the encoder; it needs simulator masks (offline)."),
    device: str = typer.Option("auto", help="cpu, cuda, cuda:N, or auto."),
    out: Optional[Path] = typer.Option(None, help="Also write the report as JSON here."),
) -> None:
    """Render the same physics states in ind and in each OoD scene, encode them, and report per slot the relative
    change of its feature (mean and max over the frames on which the slot is valid in both)."""
    from hodor_schemas import HodorError
    from hodor_bench.invariance import OOD_SCENES, check_ood_scenes, expert_record, expert_states, format_report, recording_states, run_invariance
    from hodor_sim.kitchen import check_task

    if starts < 1 or frames < 1:
        raise HodorError("--starts and --frames must be at least 1")
    cfg = precompute_config(preset, settings, device)
    chosen = check_ood_scenes(tuple(s.strip() for s in scenes.split(",")) if scenes else OOD_SCENES)
    if dataset is None:
        record, states = expert_record(check_task(task), image_size), expert_states(task, starts, frames, seed)
    else:
        record, states = recording_states(dataset, parse_episodes(episodes), frames)
        if record["task"] != task:
            raise HodorError(f"{dataset} records task {record['task']!r}, not {task!r}")
    report = run_invariance(cfg, record, states, chosen, source=dataset or "expert")
    _show(format_report(report), report, out)


@diagnose_app.command("tracker")
@setting_options(PrecomputeConfig, only=frozenset({"backbone", "input_size"}), preset_note=preset_note)
def tracker_cmd(
    settings: SettingValues,
    dataset: str = typer.Option(..., help="A hodor sim record recording (its stored states give the true masks)."),
    tracker: str = typer.Option("propagate", help="Tracker by name: propagate (label propagation over the backbone's patch features)."),
    objects: Optional[str] = typer.Option(None, help="Comma-separated kitchen objects, or all (default: the recording's task object)."),
    setting: list[str] = typer.Option([], "--setting", help="A tracker setting NAME=VALUE, for example radius=6 (repeatable)."),
    episodes: Optional[str] = typer.Option(None, help="Episodes like 0,2,5-7 (default: all)."),
    frames: str = typer.Option("dataset", help="dataset (the recording's decoded video) or render (frames rendered from its states)."),
    device: str = typer.Option("auto", help="cpu, cuda, cuda:N, or auto."),
    out: Optional[Path] = typer.Option(None, help="Also write the report as JSON here."),
) -> None:
    """Track each episode's objects from their true first-frame masks and score every tracked mask against the
    simulator's: mean IoU, lost-frame rate, and the copied first mask as the reference."""
    from tqdm import tqdm

    from hodor_bench.tracker_diagnosis import diagnose_tracker, format_report, parse_settings

    names = [o.strip() for o in objects.split(",") if o.strip()] if objects else None
    bars = []  # opened with the first tracked episode, so that an error before it is one line

    def progress(n: int) -> None:
        if not bars:
            bars.append(tqdm(unit="episode", desc="track", dynamic_ncols=True))
        bars[0].update(n)

    try:
        report = diagnose_tracker(
            dataset, tracker, parse_settings(setting), names, settings["backbone"], settings["input_size"], frames,
            parse_episodes(episodes),
            str(resolve_device(device)), progress=progress,
        )
    finally:
        for bar in bars:
            bar.close()
    _show(format_report(report), report, out)


@diagnose_app.command("localisation")
def localisation_cmd(
    cache: str = typer.Option(..., help="A cache of a random-layout kitchen recording (it holds each episode's furniture offset)."),
    representations: Optional[str] = typer.Option(None, help="Comma-separated: hodor, no-parts, scene-only, object-boxes (default: all)."),
    objects: Optional[str] = typer.Option(None, help="Comma-separated entities of the cache whose slots are read (default: all)."),
    out: Optional[Path] = typer.Option(None, help="Also write the report as JSON here."),
) -> None:
    """Regress the furniture offset from each representation's slot inputs (features and boxes, as the policy's
    tokens receive them) and report the error on held-out episodes, per camera, in cm."""
    from tqdm import tqdm

    from hodor_bench.localisation import INPUTS, diagnose_localisation, format_report

    names = lambda text: tuple(n.strip() for n in text.split(",") if n.strip())  # noqa: E731
    chosen = names(representations) if representations else tuple(INPUTS)
    bars = []  # opened once the cache is read, so that an error before it is one line

    def progress(total: int | None = None) -> None:
        if total is not None:
            bars.append(tqdm(total=total, unit="fold", desc="localisation probes", dynamic_ncols=True))
        else:
            bars[0].update(1)

    try:
        report = diagnose_localisation(cache, chosen, names(objects) if objects else (), progress)
    finally:
        for bar in bars:
            bar.close()
    _show(format_report(report), report, out)
