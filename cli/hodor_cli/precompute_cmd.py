"""`hodor precompute`: LeRobot demonstrations to a Zarr cache of HODOR slot trees."""

from pathlib import Path
from typing import Optional

import typer

from .base import app, parse_episodes


def resolve_device(device: str) -> str:
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


@app.command("precompute")
def precompute(
    dataset: str = typer.Option(..., help="LeRobot dataset folder (format v3.0), or a hub repo id with --root."),
    out: Path = typer.Option(..., help="Zarr cache to write (resumed if it exists with the same settings)."),
    root: Optional[Path] = typer.Option(None, help="Local folder of a hub dataset given by repo id."),
    preset: str = typer.Option("paper", help="paper (the paper's models), tiny-random (random tiny models, plumbing only), offline (simulator datasets)."),
    episodes: Optional[str] = typer.Option(None, help="Episodes to cache, like 0,2,5-7 (default: all)."),
    cameras: Optional[str] = typer.Option(None, help="Comma-separated camera keys (default: every observation.images.*)."),
    objects: Optional[str] = typer.Option(None, help="Entity names 'a,b', or 'all' for every object SAM proposes (no task conditioning). Default: named from each episode's task text."),
    max_objects: Optional[int] = typer.Option(None, help="K with --objects all."),
    entity_model: Optional[str] = typer.Option(None, help="Instruction-tuned LLM (hub id or path) that names the task-relevant objects."),
    boxes: Optional[Path] = typer.Option(None, help="JSON of hand-annotated first-frame boxes, used instead of the detector."),
    frames: Optional[str] = typer.Option(None, help="dataset: the dataset's frames; render: re-render them from the stored simulator states (simulator recordings; the offline preset's default)."),
    backbone: Optional[str] = typer.Option(None, help="Backbone: DINOv2 hub id or path, mobilenet_v2-imagenet, tiny-random."),
    input_size: Optional[int] = typer.Option(None, help="Square input size of the backbone."),
    detector: Optional[str] = typer.Option(None, help="Grounding DINO or OWLv2 hub id or path."),
    box_threshold: Optional[float] = typer.Option(None, help="Minimum detector score for an entity to be found."),
    sam: Optional[str] = typer.Option(None, help="SAM: vit_b, vit_l, vit_h (official checkpoints) or a checkpoint path."),
    points_per_side: Optional[int] = typer.Option(None, help="Point grid of SAM's automatic masks (part candidates)."),
    max_parts: Optional[int] = typer.Option(None, help="M: part slots per object."),
    part_inside: Optional[float] = typer.Option(None, help="Fraction of a mask's area inside an object for it to be a part."),
    redetect_every: Optional[int] = typer.Option(None, help="Re-detect every k frames and correct the tracks (0: never)."),
    mask_size: Optional[int] = typer.Option(None, help="Square size at which masks are stored for inspect-tree."),
    store_dense: bool = typer.Option(False, "--store-dense", help="Also store the patch grid (dense-feature baseline)."),
    batch_size: Optional[int] = typer.Option(None, help="Frames per backbone and SAM encoder call."),
    device: str = typer.Option("auto", help="cpu, cuda, cuda:N, or auto."),
    seed: Optional[int] = typer.Option(None, help="Seed (tiny-random weights, sampling)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing cache made with other settings."),
) -> None:
    """Encode every frame and camera of a LeRobot dataset into a three-level slot tree (scene, objects, parts)."""
    from hodor_pre.config import resolve_config
    from hodor_pre.precompute import run_precompute

    square = lambda n: None if n is None else (n, n)  # noqa: E731
    cfg = resolve_config(
        preset,
        {
            "objects": objects, "max_objects": max_objects, "entity_model": entity_model,
            "boxes_file": str(boxes) if boxes else None, "frames": frames, "backbone": backbone, "input_size": square(input_size),
            "detector": detector, "box_threshold": box_threshold, "sam": sam, "redetect_every": redetect_every,
            "mask_size": square(mask_size), "store_dense": store_dense or None, "batch_size": batch_size,
            "device": resolve_device(device), "seed": seed,
            "auto_masks": {"points_per_side": points_per_side},
            "parts": {"max_parts": max_parts, "inside": part_inside},
        },
    )
    summary = run_precompute(
        dataset, out, cfg, root=str(root) if root else None, episodes=parse_episodes(episodes),
        cameras=[c.strip() for c in cameras.split(",")] if cameras else None, overwrite=overwrite, echo=typer.echo,
    )
    _print_summary(summary, out, cfg)


def _print_summary(summary, out: Path, cfg) -> None:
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
