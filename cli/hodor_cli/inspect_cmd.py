"""`hodor inspect-tree` and `hodor inspect-cache`: look at what a slot-tree cache holds."""

from pathlib import Path
from typing import Optional

import typer

from .base import app


@app.command("inspect-tree")
def inspect_tree(
    cache: str = typer.Option(..., "--cache", help="Slot-tree cache made by `hodor precompute` (a local path or an fsspec URL such as s3://bucket/cache.zarr)."),
    episode: int = typer.Option(..., "--episode", help="Dataset episode index (as in the cache's episodes/index and the LeRobot dataset), not a position in the cache."),
    frame: Optional[int] = typer.Option(None, "--frame", help="Frame index within the episode (0 = its first frame); needed for a single-frame --out."),
    out: Optional[Path] = typer.Option(None, "--out", help="PNG (or JPG) to write: the frame, or a contact sheet with --sheet. An existing file is replaced."),
    video: Optional[Path] = typer.Option(None, "--video", help="MP4 to write: every frame of the episode, or of --frames."),
    sheet: bool = typer.Option(False, "--sheet", help="Make --out a contact sheet of --count evenly spaced frames of the episode (or of --frames)."),
    frames: Optional[str] = typer.Option(None, "--frames", help="Frames a:b of the episode for --video and --sheet (stop exclusive, like Python; a: and :b work)."),
    count: int = typer.Option(8, "--count", help="Frames on a contact sheet."),
    camera: Optional[str] = typer.Option(None, "--camera", help="Only this camera (full key or its last part, e.g. top); default one panel per camera."),
    dataset: Optional[str] = typer.Option(None, "--dataset", help="LeRobot dataset folder to read frames from, when it is no longer where the cache records it."),
    fps: Optional[float] = typer.Option(None, "--fps", help="Frame rate of --video (default: the dataset's)."),
) -> None:
    """Draw cached slot trees on their frames: object masks, boxes and names, part outlines, the scene box, and the tree beside it.

    One frame: --frame F --out tree.png. A contact sheet: --sheet --out sheet.png. A video: --video ep.mp4.
    """
    from hodor_pre.viewers.tree_figure import inspect_tree as run

    for line in run(cache, episode, frame, out, video, sheet, frames, count, camera, dataset, fps):
        typer.echo(line)


@app.command("inspect-cache")
def inspect_cache(
    cache: str = typer.Argument(..., help="Slot-tree cache made by `hodor precompute` (a local path or an fsspec URL such as s3://bucket/cache.zarr)."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON (lost spans as episode, start, stop with stop exclusive)."),
    verify: bool = typer.Option(False, "--verify", help="Read and decode every chunk of the cache, not only check that each is there."),
) -> None:
    """Summarise a cache: episodes, frames, cameras, entities, how often each object is valid, parts per object, lost spans, and what made it."""
    import json

    from hodor_pre.viewers.cache_summary import format_summary, summarize
    from hodor_schemas import open_cache
    from hodor_schemas.integrity import cache_damage, damaged_cache

    root = open_cache(cache, require_complete=False)
    damage = cache_damage(root, read=verify)
    if damage:
        raise damaged_cache(cache, root, damage)
    summary = summarize(cache)
    typer.echo(json.dumps(summary, indent=2) if as_json else format_summary(summary))
