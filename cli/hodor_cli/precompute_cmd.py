"""`hodor precompute`: LeRobot demonstrations to a Zarr cache of HODOR slot trees."""

from pathlib import Path
from typing import Optional

import typer

from hodor_pre.precompute_config import ExecutorConfig, PrecomputeConfig, preset_values, resolve_config
from hodor_pre.stage_configs import AutoMaskConfig, PartRules
from hodor_schemas.devices import resolve_device

from .base import app, parse_episodes
from .options import SettingValues, setting_options

def preset_note(cls: type, name: str) -> str | None:
    """What an option of a precompute setting says of its default: each preset's value, or None for a setting that
    no preset sets (the executor's, the preset itself)."""
    if cls is ExecutorConfig or name == "preset":
        return None
    presets: dict[str, list[str]] = {}
    for preset, value in preset_values(cls, name).items():
        presets.setdefault(_shown(value), []).append(preset)
    if len(presets) == 1:
        return f"Default: {next(iter(presets))}."
    return "Default: " + ", ".join(f"{value} ({', '.join(names)})" for value, names in presets.items()) + "."


def _shown(value) -> str:
    """A preset's value as the command line gives it: a square as its side, a flag as on or off."""
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, tuple) and len(set(value)) == 1:
        return str(value[0])
    return "none" if value is None else str(value)


def precompute_config(preset: str, settings: SettingValues, device: str) -> PrecomputeConfig:
    """The preset's config with the settings given on the command line (`setting_options` with `preset_note`)."""
    given = {name: value for name, value in settings.of(PrecomputeConfig).items() if name != "preset"}
    return resolve_config(preset, {
        **given, "device": str(resolve_device(device)),
        "auto_masks": settings.of(AutoMaskConfig), "parts": settings.of(PartRules),
    })


@app.command("precompute")
@setting_options(PrecomputeConfig, AutoMaskConfig, PartRules, ExecutorConfig, preset_note=preset_note)
def precompute(
    settings: SettingValues,
    dataset: str = typer.Option(..., help="LeRobot dataset folder (format v3.0), or a hub repo id."),
    out: Optional[str] = typer.Option(None, help="Zarr cache to write (resumed if it exists with the same settings): a local path or an fsspec URL such as s3://bucket/prefix/cache.zarr, with credentials and endpoint from the environment (AWS_ACCESS_KEY_ID, AWS_ENDPOINT_URL, ...). Default: DATASET_ROOT/hodor/PRESET.zarr, where lerobot-train --policy.type=hodor finds it."),
    root: Optional[Path] = typer.Option(None, help="Local folder of a hub dataset given by repo id (default: LeRobot's, HF_LEROBOT_HOME/REPO_ID)."),
    episodes: Optional[str] = typer.Option(None, help="Episodes to cache, like 0,2,5-7 (default: all)."),
    cameras: Optional[str] = typer.Option(None, help="Comma-separated camera keys (default: every observation.images.*)."),
    device: str = typer.Option("auto", help="cpu, cuda, cuda:N, or auto."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing cache made with other settings."),
) -> None:
    """Encode every frame and camera of a LeRobot dataset into a three-level slot tree (scene, objects, parts)."""
    from hodor_pre.precompute import run_precompute

    executor = ExecutorConfig(**settings.of(ExecutorConfig))
    cfg = precompute_config(settings["preset"], settings, device)
    if out is None:
        from hodor_pre.lerobot_io import dataset_root
        from hodor_schemas.storage import dataset_cache

        out = str(dataset_cache(dataset_root(dataset, root), cfg.preset))
    summary = run_precompute(
        dataset, out, cfg, root=str(root) if root else None, episodes=parse_episodes(episodes),
        cameras=[c.strip() for c in cameras.split(",")] if cameras else None, overwrite=overwrite, echo=typer.echo,
        executor=executor,
    )
    _print_summary(summary, out, cfg)


def _print_summary(summary, out: str, cfg) -> None:
    for line in summary.warnings[:10]:
        typer.echo(f"warning: {line}", err=True)
    if len(summary.warnings) > 10:
        typer.echo(f"warning: ... and {len(summary.warnings) - 10} more entities not found on a first frame", err=True)
    model_time = sum(v for k, v in summary.stages.items() if k not in ("load_models", "decode", "render_frames", "write", "pack"))
    typer.echo(
        f"cache {out}: {summary.episodes_done} episodes ({summary.frames} frames) encoded, "
        f"{summary.episodes_skipped} already done, {summary.seconds:.1f} s"
    )
    typer.echo("time per stage: " + ", ".join(f"{k} {v:.1f}s" for k, v in sorted(summary.stages.items(), key=lambda kv: -kv[1])))
    if summary.frames:
        typer.echo(f"model time {model_time:.1f}s, {1000 * model_time / summary.frames:.0f} ms per frame and camera pass")
    for cam, found in summary.found.items():
        parts = summary.parts_per_object[cam]
        typer.echo(f"{cam}: " + "; ".join(f"{name} found {100 * f:.0f}% of frames, {parts[name]:.1f} parts" for name, f in found.items()))
    if not cfg.for_results:
        typer.echo("note: made with randomly initialised models (tiny-random): plumbing only, not a result")
