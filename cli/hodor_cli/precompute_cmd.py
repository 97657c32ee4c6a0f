"""`hodor precompute`: LeRobot demonstrations to a Zarr cache of HODOR slot trees."""

from pathlib import Path
from typing import Optional

import typer

from hodor_schemas.devices import resolve_device

from .base import app, parse_episodes
from .options import ConfigOptions

# An option left out (None) keeps the preset's value. --device is the CLI's own: auto resolves to cuda or cpu.
PRECOMPUTE = ConfigOptions("hodor_pre.precompute_config", "PrecomputeConfig")
AUTO_MASKS = ConfigOptions("hodor_pre.segmentation", "AutoMaskConfig")
PARTS = ConfigOptions("hodor_pre.parts", "PartRules")
EXECUTOR = ConfigOptions("hodor_pre.precompute_config", "ExecutorConfig")


@app.command("precompute")
def precompute(
    dataset: str = typer.Option(..., help="LeRobot dataset folder (format v3.0), or a hub repo id."),
    out: Optional[str] = typer.Option(None, help="Zarr cache to write (resumed if it exists with the same settings): a local path or an fsspec URL such as s3://bucket/prefix/cache.zarr, with credentials and endpoint from the environment (AWS_ACCESS_KEY_ID, AWS_ENDPOINT_URL, ...). Default: DATASET_ROOT/hodor/PRESET.zarr, where lerobot-train --policy.type=hodor finds it."),
    root: Optional[Path] = typer.Option(None, help="Local folder of a hub dataset given by repo id (default: LeRobot's, HF_LEROBOT_HOME/REPO_ID)."),
    preset: str = PRECOMPUTE("preset", help="paper (the paper's models), tiny-random (random tiny models, plumbing only), offline (simulator datasets)."),
    episodes: Optional[str] = typer.Option(None, help="Episodes to cache, like 0,2,5-7 (default: all)."),
    cameras: Optional[str] = typer.Option(None, help="Comma-separated camera keys (default: every observation.images.*)."),
    objects: Optional[str] = PRECOMPUTE("objects"),
    max_objects: Optional[int] = PRECOMPUTE("max_objects", default=None),
    entity_model: Optional[str] = PRECOMPUTE("entity_model"),
    trust_remote_code: bool = PRECOMPUTE("trust_remote_code", "--trust-remote-code"),
    boxes: Optional[Path] = PRECOMPUTE("boxes_file", default=None),
    frames: Optional[str] = PRECOMPUTE("frames", default=None, extra_help="The offline preset's default is render."),
    backbone: Optional[str] = PRECOMPUTE("backbone", default=None),
    input_size: Optional[int] = PRECOMPUTE("input_size", default=None, extra_help="Given here as one side."),
    detector: Optional[str] = PRECOMPUTE("detector", default=None),
    box_threshold: Optional[float] = PRECOMPUTE("box_threshold", default=None),
    sam: Optional[str] = PRECOMPUTE("sam", default=None),
    points_per_side: Optional[int] = AUTO_MASKS("points_per_side", default=None, extra_help="Of SAM's automatic masks."),
    points_per_object: Optional[int] = AUTO_MASKS("points_per_object", default=None, extra_help="Of SAM's automatic masks, which propose the part candidates."),
    max_parts: Optional[int] = PARTS("max_parts", default=None),
    part_inside: Optional[float] = PARTS("inside", default=None),
    tracker: Optional[str] = PRECOMPUTE("tracker", default=None, extra_help="Default: sam2 with the paper preset, propagate with the others."),
    sam2_model: Optional[str] = PRECOMPUTE("sam2_model", default=None),
    redetect_every: Optional[int] = PRECOMPUTE("redetect_every", default=None),
    mask_size: Optional[int] = PRECOMPUTE("mask_size", default=None, extra_help="Given here as one side: a square."),
    store_dense: bool = PRECOMPUTE("store_dense", "--store-dense"),
    slot_features: Optional[str] = PRECOMPUTE("slot_features", default=None),
    crop_size: Optional[int] = PRECOMPUTE("crop_size", default=None, extra_help="Given here as one side: a square."),
    batch_size: Optional[int] = PRECOMPUTE("batch_size", default=None),
    device: str = typer.Option("auto", help="cpu, cuda, cuda:N, or auto."),
    precision: Optional[str] = PRECOMPUTE("precision", default=None),
    seed: Optional[int] = PRECOMPUTE("seed", default=None),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing cache made with other settings."),
    executor: str = EXECUTOR("executor"),
    address: Optional[str] = EXECUTOR("address"),
    workers: Optional[int] = EXECUTOR("workers"),
    gpus_per_worker: float = EXECUTOR("gpus_per_worker"),
) -> None:
    """Encode every frame and camera of a LeRobot dataset into a three-level slot tree (scene, objects, parts)."""
    from hodor_pre.precompute_config import ExecutorConfig, resolve_config
    from hodor_pre.precompute import run_precompute

    executor_config = ExecutorConfig(executor, address, workers, gpus_per_worker)
    square = lambda n: None if n is None else (n, n)  # noqa: E731
    cfg = resolve_config(
        preset,
        {
            "objects": objects, "max_objects": max_objects, "entity_model": entity_model,
            "trust_remote_code": trust_remote_code or None,
            "boxes_file": str(boxes) if boxes else None, "frames": frames, "backbone": backbone, "input_size": input_size,
            "detector": detector, "box_threshold": box_threshold, "sam": sam, "tracker": tracker, "sam2_model": sam2_model,
            "redetect_every": redetect_every,
            "mask_size": square(mask_size), "store_dense": store_dense or None, "slot_features": slot_features,
            "crop_size": square(crop_size), "batch_size": batch_size,
            "device": str(resolve_device(device)), "precision": precision, "seed": seed,
            "auto_masks": {"points_per_side": points_per_side, "points_per_object": points_per_object},
            "parts": {"max_parts": max_parts, "inside": part_inside},
        },
    )
    if out is None:
        from hodor_pre.lerobot_io import dataset_root
        from hodor_schemas.storage import dataset_cache

        out = str(dataset_cache(dataset_root(dataset, root), preset))
    summary = run_precompute(
        dataset, out, cfg, root=str(root) if root else None, episodes=parse_episodes(episodes),
        cameras=[c.strip() for c in cameras.split(",")] if cameras else None, overwrite=overwrite, echo=typer.echo,
        executor=executor_config,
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
