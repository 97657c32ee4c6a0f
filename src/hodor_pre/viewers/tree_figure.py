"""`hodor inspect-tree`: cached slot trees drawn on their frames, for a person checking detections, tracks and parts.

Per camera, the frame (upscaled when small) carries each valid object's mask filled in the object's own
colour with its contour, box and name; its parts outlined in shades of that colour; a lost object's last
box dashed; the scene box as a white frame. Beside it the tree (scene -> objects -> parts) lists every
slot's box, mask area and feature norm. A header names the cache, episode, frame and task; a legend
explains the marks. A single frame, a contact sheet of evenly spaced frames and a video of a run of
frames are all drawn by the same `FramePainter` (`painting`), with the primitives of `drawing`.

This module reads the frames (`FrameSource`) and writes the pictures: PNG or JPG, and mp4 through `video`.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from hodor_schemas import HodorError
from hodor_schemas.files import atomic_path, writable

from .cache_summary import NOT_A_RESULT, CacheView
from .drawing import Canvas
from .painting import SHEET_FIT, EpisodeSlots, FramePainter, sheet
from .video import write_mp4


class FrameSource:
    """The dataset frames behind a cache, checked against what the cache recorded about them."""

    def __init__(self, view: CacheView, slots: EpisodeSlots, dataset: str | None):
        from .. import lerobot_io  # lerobot only when frames are drawn from the dataset

        self._io = lerobot_io
        recorded = (view.attrs.get("dataset") or {}).get("root")
        if dataset is not None and not Path(dataset).is_dir():
            raise HodorError(f"`dataset` {dataset} does not exist: pass the LeRobot dataset folder the cache was made from")
        if dataset is None:
            if not recorded:
                raise HodorError(f"{view.path} does not record where its dataset is: pass `dataset` DIR (the LeRobot dataset it was made from)")
            if not Path(recorded).exists():
                raise HodorError(f"the dataset {recorded} this cache was made from does not exist: pass `dataset` DIR to say where it is now")
            dataset = recorded
        pos = slots.pos
        episode = view.episodes[pos]
        self.src = lerobot_io.open_lerobot(str(dataset), None, [episode], slots.cameras)
        length = int(self.src.meta.episodes[episode]["length"])
        if length != view.lengths[pos]:
            raise HodorError(
                f"episode {episode} has {length} frames in {dataset} but {view.lengths[pos]} in the cache: "
                "`dataset` points at another dataset: pass the one the cache was made from"
            )
        self.view, self.episode = view, episode
        self.timestamps = slots.timestamps  # (L,) as precompute decoded them

    def frames(self, cam: str, frames: list[int]) -> np.ndarray:
        """(N, H, W, 3) uint8: the episode's `frames` (indices within the episode)."""
        images = self._io.decode_frames(self.src, self.episode, cam, self.timestamps[frames])
        expected = (self.view.attrs.get("feature_dims", {}).get(cam) or {}).get("image_size")
        if expected and tuple(images.shape[1:3]) != tuple(expected):
            raise HodorError(
                f"{cam} frames are {images.shape[1]}x{images.shape[2]} in the dataset but the cache was made from "
                f"{expected[0]}x{expected[1]} frames: `dataset` points at another dataset; pass the one the cache was made from"
            )
        return images


def write_png(path: Path, canvas: Canvas) -> tuple[int, int]:
    """Write the canvas as an image (format from the suffix); returns its (H, W)."""
    img = canvas.finish()
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
            raise HodorError(f"cannot write {path}: check that its folder is writable")
    return img.shape[:2]


def write_video(path: Path, painter: FramePainter, source: FrameSource, frames: list[int], fps: float, batch: int = 32) -> int:
    """Draw `frames` (consecutive) of the painter's episode into an mp4; returns the number of frames written."""
    slots = painter.slots
    lines = {cam: slots.max_tree_lines(cam, frames) for cam in slots.cameras}

    def drawn():
        for i in range(0, len(frames), batch):
            chunk = frames[i:i + batch]
            images = {cam: source.frames(cam, chunk) for cam in slots.cameras}  # decoded a batch at a time
            for j, t in enumerate(chunk):
                yield painter.frame(t, {cam: images[cam][j] for cam in slots.cameras}, lines).finish()

    return write_mp4(path, drawn(), fps)


def parse_frames(spec: str, length: int) -> list[int]:
    """'a:b' (stop exclusive, either end may be left out) -> frames a..b-1 of an episode of `length` frames."""
    try:
        a, sep, b = spec.partition(":")
        if not sep:
            raise ValueError
        start, stop = int(a) if a.strip() else 0, int(b) if b.strip() else length
    except ValueError:
        raise HodorError(f"`frames` {spec!r} is not a range like 10:40 (stop exclusive; 10: or :40 also work)") from None
    if start >= stop:
        raise HodorError(f"`frames` {spec} is empty: the stop (exclusive) must be greater than the start")
    if not 0 <= start < stop <= length:
        raise HodorError(f"`frames` {spec} is out of range: the episode has {length} frames, so use a range within 0:{length}")
    return list(range(start, stop))


def inspect_tree(
    cache: str | Path, episode: int, frame: int | None = None, out: Path | None = None, video: Path | None = None,
    contact_sheet: bool = False, frames: str | None = None, count: int = 8, camera: str | None = None,
    dataset: str | None = None, fps: float | None = None,
) -> list[str]:
    """Draw what was asked (a frame or a contact sheet to `out`, a video to `video`); returns one line per file."""
    if out is None and video is None:
        raise HodorError("nothing to write: pass `out` tree.png (one frame, or a contact sheet with `sheet`) and/or `video` out.mp4")
    if out is not None and out.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise HodorError(f"`out` {out} must end in .png or .jpg")
    if video is not None and video.suffix.lower() != ".mp4":
        raise HodorError(f"`video` {video} must end in .mp4")
    if out is not None and not contact_sheet and frame is None:
        raise HodorError("`frame` F is required for a single-frame picture (or pass `sheet` for a contact sheet)")
    if count < 1:
        raise HodorError(f"`count` {count} must be at least 1")
    if fps is not None and fps <= 0:
        raise HodorError(f"`fps` {fps:g} must be positive, or left out for the dataset's frame rate")

    view = CacheView(cache)
    pos = view.position(episode)
    if out is not None and not contact_sheet:
        view.check_frame(pos, frame)
    cameras = [view.camera(camera)] if camera else view.cameras
    run = parse_frames(frames, view.lengths[pos]) if frames else list(range(view.lengths[pos]))
    slots = EpisodeSlots(view, pos, cameras, block=1 if video is None else 32)
    source = FrameSource(view, slots, dataset)
    written = []
    if out is not None and contact_sheet:
        picks = sorted(set(np.linspace(run[0], run[-1], min(count, len(run))).round().astype(int).tolist()))
        painter = FramePainter(view, slots, SHEET_FIT)
        images = {cam: source.frames(cam, picks) for cam in cameras}
        with writable("--out", out):
            h, w = write_png(out, sheet(painter, picks, images))
        written.append(f"wrote {out} ({w}x{h}): contact sheet of episode {episode}, frames {', '.join(map(str, picks))}")
    elif out is not None:
        painter = FramePainter(view, slots)
        images = {cam: source.frames(cam, [frame])[0] for cam in cameras}
        with writable("--out", out):
            h, w = write_png(out, painter.frame(frame, images))
        written.append(f"wrote {out} ({w}x{h}): episode {episode}, frame {frame}")
    if video is not None:
        rate = fps or float((view.attrs.get("dataset") or {}).get("fps") or 10)
        with writable("--video", video):
            n = write_video(video, FramePainter(view, slots), source, run, rate)
        written.append(f"wrote {video}: episode {episode}, frames {run[0]}:{run[-1] + 1} ({n} frames at {rate:g} fps)")
    if not view.for_results:
        written.append(f"note: {NOT_A_RESULT} (preset {view.attrs.get('preset')})")
    return written
