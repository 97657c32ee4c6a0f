"""`hodor inspect-tree`: cached slot trees drawn on their frames, for a person checking detections, tracks and parts.

Per camera, the frame (upscaled when small) carries each valid object's mask filled in the object's own
colour with its contour, box and name; its parts outlined in shades of that colour; a lost object's last
box dashed; the scene box as a white frame. Beside it the tree (scene -> objects -> parts) lists every
slot's box, mask area and feature norm. A header names the cache, episode, frame and task; a legend
explains the marks. A single frame, a contact sheet of evenly spaced frames and a video of a run of
frames are all drawn by the same `FramePainter`.

Shapes are drawn with OpenCV on numpy arrays, vectorised; text is drawn last, in one Pillow pass per
picture, in DejaVu Sans Mono (shipped with matplotlib) so that labels are crisp and the tree's columns
line up.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from hodor_schemas import HodorError, SlotTree, read_tree

from .inspect_cache import NOT_A_RESULT, CacheView

FONT_PX = 17
"""Text size: DejaVu's capitals are 0.73 em, so letters are at least 12 pixels high."""
ALPHA = 0.45
"""Opacity of an object's mask fill: the frame stays visible underneath."""
BG, FG, DIM, WARN = (28, 28, 32), (235, 235, 235), (150, 150, 150), (255, 110, 90)
BANNER = (190, 30, 30)
WHITE, BLACK = (255, 255, 255), (0, 0, 0)
PALETTE = (
    (255, 127, 14), (31, 160, 255), (230, 50, 200), (60, 210, 60), (255, 215, 0),
    (148, 103, 255), (0, 220, 200), (255, 80, 80), (160, 230, 40), (255, 150, 200),
)
"""Object colours (RGB) in slot order: saturated, far apart in hue, none grey (grey reads as disabled)."""
PAD = 10
FRAME_FIT = (384, 960)
"""A single frame or video is drawn with its longer side in this range: small frames upscaled, huge ones shrunk."""
SHEET_FIT = (256, 480)
MARKS = (
    "filled: object mask, with its box and name; outline: a part, in a shade of its object's colour; "
    "dashed: last box of a lost object; white frame: the scene box."
)
TREE_KEY = "Tree: box x0 y0 x1 y1 as fractions of the frame, area = mask % of the frame, |f| = L2 norm of the slot feature."


def object_colour(k: int) -> tuple[int, int, int]:
    if k < len(PALETTE):
        return PALETTE[k]
    hue = int((k * 0.618034 % 1.0) * 180)  # golden-angle hues stay apart however many objects there are
    rgb = cv2.cvtColor(np.uint8([[[hue, 220, 255]]]), cv2.COLOR_HSV2RGB)[0, 0]
    return tuple(int(v) for v in rgb)


def _mix(colour, other, f: float) -> tuple[int, int, int]:
    return tuple(int(round(c * (1 - f) + o * f)) for c, o in zip(colour, other))


def part_shade(colour, j: int) -> tuple[int, int, int]:
    """Shade of the j-th part (0-based) of an object: alternately lighter and darker than its colour."""
    steps = ((WHITE, 0.55), (BLACK, 0.45), (WHITE, 0.8), (BLACK, 0.7))
    other, f = steps[j % len(steps)]
    return _mix(colour, other, f)


def _ink_on(colour) -> tuple[int, int, int]:
    """Black or white, whichever reads better on `colour`."""
    return BLACK if 0.299 * colour[0] + 0.587 * colour[1] + 0.114 * colour[2] > 140 else WHITE


@functools.lru_cache(maxsize=None)
def font(bold: bool = False):
    import matplotlib
    from PIL import ImageFont

    name = "DejaVuSansMono-Bold.ttf" if bold else "DejaVuSansMono.ttf"
    return ImageFont.truetype(str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / name), FONT_PX)


def line_height() -> int:
    ascent, descent = font().getmetrics()
    return ascent + descent + 3


def text_width(text: str, bold: bool = False) -> int:
    return int(math.ceil(font(bold).getlength(text)))


@dataclass
class Canvas:
    """An RGB image with text queued on it; `finish` draws the text in one pass."""

    img: np.ndarray  # (H, W, 3) uint8
    texts: list[tuple[int, int, str, tuple, bool]] = field(default_factory=list)  # x, y, text, colour, bold

    @classmethod
    def blank(cls, height: int, width: int, colour=BG) -> "Canvas":
        return cls(np.full((height, width, 3), colour, np.uint8))

    @property
    def height(self) -> int:
        return self.img.shape[0]

    @property
    def width(self) -> int:
        return self.img.shape[1]

    def text(self, x: int, y: int, text: str, fill=FG, bold: bool = False, bg=None) -> int:
        """Queue `text` with its top-left at (x, y) (on a filled `bg` box if given); returns its width."""
        width = text_width(text, bold)
        if bg is not None:
            cv2.rectangle(self.img, (x - 3, y), (x + width + 3, y + line_height() - 1), bg, -1)
        self.texts.append((x, y + 1, text, fill, bold))
        return width

    def paste(self, other: "Canvas", x: int, y: int) -> None:
        self.img[y:y + other.height, x:x + other.width] = other.img
        self.texts += [(tx + x, ty + y, *rest) for tx, ty, *rest in other.texts]

    def finish(self) -> np.ndarray:
        from PIL import Image, ImageDraw

        image = Image.fromarray(self.img)
        draw = ImageDraw.Draw(image)
        for x, y, text, fill, bold in self.texts:
            draw.text((x, y), text, fill=tuple(fill), font=font(bold))
        return np.asarray(image)


def fit_size(h: int, w: int, fit: tuple[int, int]) -> tuple[int, int]:
    """Display (H, W): an integer upscale when the frame is small (pixels stay sharp squares), a shrink when huge."""
    lo, hi = fit
    long = max(h, w)
    if long < lo:
        s = math.ceil(lo / long)
        return h * s, w * s
    if long > hi:
        return round(h * hi / long), round(w * hi / long)
    return h, w


def resize_mask(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """A stored (h, w) mask at display size (H, W), nearest neighbour as the cache stored it."""
    return cv2.resize(mask.astype(np.uint8), (size[1], size[0]), interpolation=cv2.INTER_NEAREST).astype(bool)


def _pixel_box(box: np.ndarray, size: tuple[int, int]) -> tuple[tuple[int, int], tuple[int, int]]:
    H, W = size
    x0, y0, x1, y1 = np.asarray(box, np.float64) * [W, H, W, H]
    return (int(round(x0)), int(round(y0))), (int(round(x1)) - 1, int(round(y1)) - 1)


def _dashed_rectangle(img: np.ndarray, p0, p1, colour, thickness: int = 2, dash: int = 8) -> None:
    (x0, y0), (x1, y1) = p0, p1
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
    for (ax, ay), (bx, by) in zip(corners, corners[1:]):
        n = max(abs(bx - ax), abs(by - ay), 1)
        at = lambda s: (ax + (bx - ax) * s // n, ay + (by - ay) * s // n)  # noqa: E731
        for s in range(0, n, 2 * dash):
            cv2.line(img, at(s), at(min(s + dash, n)), colour, thickness)


def _outline(img: np.ndarray, mask: np.ndarray, colour, thickness: int) -> None:
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(img, contours, -1, colour, thickness)


@dataclass
class SlotState:
    """How one object slot of one frame reads: valid, lost (expected but invalid) or not expected."""

    valid: bool
    label: str  # "" when valid, else "lost" or the cache's reason for an empty slot ("not in task", "no proposal")
    last_seen: int  # frame of the episode where the slot was last valid (-1: not yet in this episode)
    last_box: np.ndarray  # (4,) the box it had then


def parts_of(tree: SlotTree, k: int) -> list[int]:
    """Part slots whose stored parent is object k, in slot order."""
    return [int(p) for p in np.flatnonzero(tree.part_valid & (tree.part_parent == k))]


def draw_overlay(frame: np.ndarray, tree: SlotTree, states: list[SlotState], names: list[str], size: tuple[int, int]) -> Canvas:
    """The frame at display `size` (H, W) with one camera's slot tree of that frame drawn on it."""
    H, W = size
    interp = cv2.INTER_NEAREST if H >= frame.shape[0] else cv2.INTER_AREA
    canvas = Canvas(cv2.resize(frame, (W, H), interpolation=interp))
    img = canvas.img
    thick = 2 if max(H, W) >= 200 else 1
    masks = {k: resize_mask(tree.object_mask[k], size) for k, s in enumerate(states) if s.valid}
    for k, m in masks.items():  # fills first, so every outline and box stays on top of every fill
        img[m] = (img[m] * (1 - ALPHA) + np.array(object_colour(k)) * ALPHA).astype(np.uint8)
    for k in masks:
        for j, p in enumerate(parts_of(tree, k)):
            _outline(img, resize_mask(tree.part_mask[p], size), part_shade(object_colour(k), j), thick)
    for k, m in masks.items():
        _outline(img, m, object_colour(k), 1)
        cv2.rectangle(img, *_pixel_box(tree.object_box[k], size), object_colour(k), thick)
    cv2.rectangle(img, *_pixel_box(tree.scene_box, size), WHITE, 1)

    taken: list[tuple[int, int, int, int]] = []
    corner = 0  # lost objects never seen in this episode are listed down the top-left corner
    for k, state in enumerate(states):
        colour = object_colour(k)
        if state.valid:
            text, bg, ink, box = f"{k} {names[k]}", colour, _ink_on(colour), tree.object_box[k]
        elif state.label == "lost":
            text, bg, ink, box = f"{k} {names[k]}: lost", BG, colour, state.last_box if state.last_seen >= 0 else None
            if box is not None:
                _dashed_rectangle(img, *_pixel_box(box, size), colour, thick)
        else:
            continue  # a slot no object was expected in says so in the tree, not on the picture
        if box is None:
            x, y = 4, 4 + corner * line_height()
            corner += 1
        else:
            (x, y), _ = _pixel_box(box, size)
            y -= line_height()  # above the box when there is room, otherwise inside it
            if y < 0:
                y += line_height()
        canvas.text(*_place(x, y, text_width(text) + 6, line_height(), W, H, taken), text, ink, bg=bg)
    return canvas


def _place(x: int, y: int, w: int, h: int, W: int, H: int, taken: list) -> tuple[int, int]:
    """A label position near (x, y), inside the image, moved down past labels already placed."""
    x = min(max(3, x), max(3, W - w))
    y = min(max(0, y), max(0, H - h))
    for _ in range(len(taken) + 1):
        hit = next((t for t in taken if x < t[0] + t[2] and t[0] < x + w and y < t[1] + t[3] and t[1] < y + h), None)
        if hit is None:
            break
        y = hit[1] + hit[3] if hit[1] + hit[3] + h <= H else max(0, hit[1] - h)
    taken.append((x, y, w, h))
    return x + 3, y


def _fmt_box(box) -> str:
    return " ".join(f"{v:4.2f}" for v in np.asarray(box, np.float64))


def _norm(feature) -> float:
    return float(np.linalg.norm(np.asarray(feature, np.float32)))


def tree_lines(tree: SlotTree, states: list[SlotState]) -> int:
    """Lines the tree column needs for this frame (title, header, scene, objects, valid parts)."""
    return 3 + len(states) + sum(len(parts_of(tree, k)) for k, s in enumerate(states) if s.valid)


def tree_width(names: list[str]) -> int:
    return text_width("x" * _name_field(names)) + text_width(" 0.00 0.00 0.00 0.00  100.0%  000.00") + 2 * PAD


def _name_field(names: list[str]) -> int:
    """Characters before the box column: a swatch, the longest "k name", and a gap of three."""
    return max([len(f"{k} {n}") + 5 for k, n in enumerate(names)] + [len("  └ ■ part 10") + 3])


def draw_tree(tree: SlotTree, states: list[SlotState], names: list[str], title: str, lines: int) -> Canvas:
    """The tree column: scene -> objects -> parts, one line per slot, with box, mask area and feature norm."""
    lh = line_height()
    canvas = Canvas.blank(lines * lh + 2 * PAD, tree_width(names))
    nf = _name_field(names)
    col = lambda n: PAD + round(n * font().getlength("x"))  # noqa: E731  (x of the n-th character column)
    y = PAD
    canvas.text(col(0), y, title, bold=True)
    y += lh
    canvas.text(col(0), y, "slot".ljust(nf) + "  x0   y0   x1   y1    area     |f|", DIM)
    y += lh
    canvas.text(col(0), y, "scene".ljust(nf) + f"{_fmt_box(tree.scene_box)}       -  {_norm(tree.scene_feature):6.2f}")
    for k, state in enumerate(states):
        y += lh
        colour = object_colour(k)
        cv2.rectangle(canvas.img, (col(0), y + 4), (col(1), y + lh - 5), colour, -1)
        name = f"{k} {names[k]}"
        if not state.valid:
            if state.label == "lost":
                seen = f"last seen frame {state.last_seen}" if state.last_seen >= 0 else "not seen yet in this episode"
                canvas.text(col(2), y, name.ljust(nf - 2) + f"LOST ({seen})", WARN)
            else:
                canvas.text(col(2), y, name.ljust(nf - 2) + state.label, DIM)
            continue
        area = 100 * float(tree.object_mask[k].mean())
        canvas.text(col(2), y, name.ljust(nf - 2) + f"{_fmt_box(tree.object_box[k])}  {area:5.1f}%  {_norm(tree.object_feature[k]):6.2f}")
        parts = parts_of(tree, k)
        for j, p in enumerate(parts):
            y += lh
            branch = "└" if j == len(parts) - 1 else "├"
            canvas.text(col(2), y, branch, DIM)
            cv2.rectangle(canvas.img, (col(4), y + 5), (col(5) - 1, y + lh - 6), part_shade(colour, j), 2)
            area = 100 * float(tree.part_mask[p].mean())
            canvas.text(col(6), y, f"part {j + 1}".ljust(nf - 6) + f"{_fmt_box(tree.part_box[p])}  {area:5.1f}%  {_norm(tree.part_feature[p]):6.2f}")
    return canvas


def _wrapped(text: str, width: int) -> list[str]:
    lines, line = [], ""
    for word in text.split():
        candidate = f"{line} {word}".strip()
        if line and text_width(candidate) > width:
            lines.append(line)
            line = word
        else:
            line = candidate
    return lines + [line] if line else lines


def _truncate(text: str, width: int, bold: bool = False) -> str:
    if text_width(text, bold) <= width:
        return text
    while text and text_width(text + "...", bold) > width:
        text = text[:-1]
    return text + "..."


def draw_header(width: int, first: str, second: str, banner: str | None) -> Canvas:
    """Two lines naming what is drawn, under a red `banner` when there is one."""
    lh = line_height()
    canvas = Canvas.blank((3 if banner else 2) * lh + PAD, width)
    y = PAD // 2
    if banner:
        cv2.rectangle(canvas.img, (0, 0), (width - 1, lh + PAD // 2), BANNER, -1)
        canvas.text(PAD, y, _truncate(banner, width - 2 * PAD, bold=True), WHITE, bold=True)
        y += lh + PAD // 2
    canvas.text(PAD, y, _truncate(first, width - 2 * PAD, bold=True), bold=True)
    canvas.text(PAD, y + lh, _truncate(second, width - 2 * PAD), DIM)
    return canvas


def draw_legend(width: int, names: list[str], explain: str) -> Canvas:
    """Entity swatches, then `explain` (what the marks mean), wrapped to `width`."""
    lh = line_height()
    swatches: list[list[tuple[int, str]]] = [[]]
    x = PAD
    for k, name in enumerate(names):
        w = text_width(f"{k} {name}") + lh + 16
        if x + w > width - PAD and swatches[-1]:
            swatches.append([])
            x = PAD
        swatches[-1].append((k, name))
        x += w
    text = _wrapped(explain, width - 2 * PAD)
    canvas = Canvas.blank((len(swatches) + len(text)) * lh + PAD, width)
    y = PAD // 2
    for row in swatches:
        x = PAD
        for k, name in row:
            cv2.rectangle(canvas.img, (x, y + 3), (x + lh - 8, y + lh - 5), object_colour(k), -1)
            x += lh - 2 + canvas.text(x + lh - 2, y, f"{k} {name}") + 14
        y += lh
    for line in text:
        canvas.text(PAD, y, line, DIM)
        y += lh
    return canvas


def stack(parts: list[Canvas], width: int) -> Canvas:
    """Canvases one below another, left-aligned on a background `width` wide."""
    out = Canvas.blank(sum(p.height for p in parts), width)
    y = 0
    for p in parts:
        out.paste(p, 0, y)
        y += p.height
    return out


class EpisodeSlots:
    """One episode's per-frame slot data for the chosen cameras: validity and boxes at hand, masks on demand.

    Masks are read `block` frames at a time: each zarr read costs milliseconds whatever its size, so a
    video reads them in blocks while a contact sheet, which skips through the episode, reads one frame.
    """

    def __init__(self, view: CacheView, pos: int, cameras: list[str], block: int = 32):
        self.view, self.pos, self.cameras, self.block = view, pos, cameras, block
        self._cached: dict[str, tuple[int, SlotTree]] = {}  # camera -> (first frame, trees of the block)
        self.rows = view.rows(pos)
        self.timestamps = view.root["frames/timestamp"][self.rows]  # (L,)
        self.valid, self.box, self.last_seen, self.expected, self.part_count = {}, {}, {}, {}, {}
        for cam in cameras:
            tree = read_tree(view.root, cam, self.rows)  # no masks: cheap for a whole episode
            valid = tree.object_valid  # (L, K)
            self.valid[cam], self.box[cam] = valid, tree.object_box
            seen = np.where(valid, np.arange(len(valid))[:, None], -1)
            self.last_seen[cam] = np.maximum.accumulate(seen, axis=0)  # (L, K) last valid frame so far
            self.expected[cam] = view.expected(cam)[pos]  # (K,)
            self.part_count[cam] = tree.part_valid.sum(1)  # (L,)

    def tree(self, cam: str, t: int) -> SlotTree:
        """Frame t's tree, masks included."""
        first, trees = self._cached.get(cam, (-1, None))
        if trees is None or not first <= t < first + len(trees.object_valid):
            first = t
            stop = min(self.rows.start + t + self.block, self.rows.stop)
            trees = read_tree(self.view.root, cam, slice(self.rows.start + t, stop), masks=True)
            self._cached[cam] = (first, trees)
        return trees.frame(t - first)

    def states(self, cam: str, t: int) -> list[SlotState]:
        out = []
        for k in range(len(self.view.entities)):
            last = int(self.last_seen[cam][t, k])
            box = self.box[cam][last, k] if last >= 0 else np.zeros(4, np.float32)
            if self.valid[cam][t, k]:
                out.append(SlotState(True, "", t, box))
            else:
                out.append(SlotState(False, "lost" if self.expected[cam][k] else self.view.uninvolved, last, box))
        return out

    def max_tree_lines(self, cam: str, frames: list[int]) -> int:
        """Tree lines of the busiest of `frames`, so every video frame gets the same layout."""
        K = len(self.view.entities)
        return 3 + K + int(self.part_count[cam][frames].max())


class FrameSource:
    """The dataset frames behind a cache, checked against what the cache recorded about them."""

    def __init__(self, view: CacheView, slots: EpisodeSlots, dataset: str | None):
        from . import lerobot_io

        self._io = lerobot_io
        recorded = (view.attrs.get("dataset") or {}).get("root")
        if dataset is not None and not Path(dataset).is_dir():
            raise HodorError(f"--dataset {dataset} does not exist: pass the LeRobot dataset folder the cache was made from")
        if dataset is None:
            if not recorded:
                raise HodorError(f"{view.path} does not record where its dataset is: pass --dataset DIR (the LeRobot dataset it was made from)")
            if not Path(recorded).exists():
                raise HodorError(f"the dataset {recorded} this cache was made from does not exist: pass --dataset DIR to say where it is now")
            dataset = recorded
        pos = slots.pos
        episode = view.episodes[pos]
        self.src = lerobot_io.open_lerobot(str(dataset), None, [episode], slots.cameras)
        length = int(self.src.meta.episodes[episode]["length"])
        if length != view.lengths[pos]:
            raise HodorError(
                f"episode {episode} has {length} frames in {dataset} but {view.lengths[pos]} in the cache: "
                "--dataset points at another dataset than the one the cache was made from"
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
                f"{expected[0]}x{expected[1]} frames: --dataset points at another dataset"
            )
        return images


class FramePainter:
    """Draws frames of one episode: each camera's overlay beside its tree, under a header, over a legend."""

    def __init__(self, view: CacheView, slots: EpisodeSlots, fit: tuple[int, int] = FRAME_FIT):
        self.view, self.slots = view, slots
        self.names = view.entities
        dims = view.attrs.get("feature_dims", {})
        self.size = {cam: fit_size(*dims[cam]["image_size"], fit) for cam in slots.cameras}
        preset = view.attrs.get("preset")
        self.banner = None if view.for_results else f"{NOT_A_RESULT.upper()} (preset {preset}: plumbing only)"

    def title(self, cam: str) -> str:
        H, W = self.view.attrs["feature_dims"][cam]["image_size"]
        shown = self.size[cam][0] / H
        return f"{cam}  {W}x{H}" + (f", shown x{shown:.2g}" if shown != 1 else "")

    def panel_width(self) -> int:
        return max(self.size[c][1] for c in self.slots.cameras) + tree_width(self.names) + PAD

    def frame(self, t: int, images: dict[str, np.ndarray], lines: dict[str, int] | None = None) -> Canvas:
        """Frame t of the episode; `lines` fixes each camera's tree height (a video's frames must agree)."""
        slots, view = self.slots, self.view
        width = self.panel_width()
        L = view.lengths[slots.pos]
        header = draw_header(
            width,
            f"{view.path.name}  episode {view.episodes[slots.pos]}  frame {t} (of 0-{L - 1})  t={slots.timestamps[t]:.2f}s",
            f"task: {view.task(slots.pos) or '(none)'}",
            self.banner,
        )
        panels = []
        for cam in slots.cameras:
            tree, states = slots.tree(cam, t), slots.states(cam, t)
            overlay = draw_overlay(images[cam], tree, states, self.names, self.size[cam])
            column = draw_tree(tree, states, self.names, self.title(cam), (lines or {}).get(cam, tree_lines(tree, states)))
            panel = Canvas.blank(max(overlay.height, column.height) + PAD, width)
            panel.paste(overlay, 0, 0)
            panel.paste(column, overlay.width + PAD // 2, 0)
            panels.append(panel)
        return stack([header, *panels, draw_legend(width, self.names, f"{MARKS} {TREE_KEY}")], width)


def sheet(painter: FramePainter, frames: list[int], images: dict[str, np.ndarray], columns: int = 4) -> Canvas:
    """A contact sheet: the overlays of `frames` (one row of tiles per camera and step), captioned with frame and time."""
    slots, view = painter.slots, painter.view
    lh = line_height()
    tile_w = max(painter.size[c][1] for c in slots.cameras)
    tile_h = sum(painter.size[c][0] + lh for c in slots.cameras)
    columns = min(columns, len(frames))
    width = max(columns * (tile_w + PAD) + PAD, 640)
    grid = Canvas.blank(math.ceil(len(frames) / columns) * (tile_h + lh + PAD), width)
    for i, t in enumerate(frames):
        x, y = PAD + (i % columns) * (tile_w + PAD), (i // columns) * (tile_h + lh + PAD)
        grid.text(x, y, f"frame {t}  t={slots.timestamps[t]:.2f}s", bold=True)
        y += lh
        for cam in slots.cameras:
            states = slots.states(cam, t)
            lost = [f"{k} {painter.names[k]}" for k, s in enumerate(states) if s.label == "lost"]
            caption = cam.rsplit(".", 1)[-1] + (f"  lost: {', '.join(lost)}" if lost else "")
            grid.text(x, y, _truncate(caption, tile_w), WARN if lost else DIM)
            grid.paste(draw_overlay(images[cam][i], slots.tree(cam, t), states, painter.names, painter.size[cam]), x, y + lh)
            y += lh + painter.size[cam][0]
    L = view.lengths[slots.pos]
    header = draw_header(
        width, f"{view.path.name}  episode {view.episodes[slots.pos]}  frames {', '.join(map(str, frames))} (of 0-{L - 1})",
        f"task: {view.task(slots.pos) or '(none)'}", painter.banner,
    )
    return stack([header, grid, draw_legend(width, painter.names, MARKS)], width)


@contextlib.contextmanager
def atomic_path(path: Path):
    """A temporary path beside `path` (same suffix, so writers pick the format) renamed onto it on success."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.partial-{os.getpid()}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_png(path: Path, canvas: Canvas) -> tuple[int, int]:
    """Write the canvas as an image (format from the suffix); returns its (H, W)."""
    img = canvas.finish()
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
            raise HodorError(f"cannot write {path}: check that its folder is writable")
    return img.shape[:2]


def _even(img: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Pad to `shape` (even height and width, which mp4 encoders need)."""
    out = np.zeros((*shape, 3), np.uint8)
    out[: img.shape[0], : img.shape[1]] = img
    return out


def write_video(path: Path, painter: FramePainter, source: FrameSource, frames: list[int], fps: float, batch: int = 32) -> int:
    """Draw `frames` (consecutive) of the painter's episode into an mp4; returns the number of frames written."""
    slots = painter.slots
    lines = {cam: slots.max_tree_lines(cam, frames) for cam in slots.cameras}
    writer, shape = None, None
    with atomic_path(path) as tmp:
        try:
            for i in range(0, len(frames), batch):
                chunk = frames[i:i + batch]
                images = {cam: source.frames(cam, chunk) for cam in slots.cameras}  # decoded a batch at a time
                for j, t in enumerate(chunk):
                    img = painter.frame(t, {cam: images[cam][j] for cam in slots.cameras}, lines).finish()
                    if writer is None:
                        shape = (img.shape[0] + img.shape[0] % 2, img.shape[1] + img.shape[1] % 2)
                        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (shape[1], shape[0]))
                        if not writer.isOpened():
                            raise HodorError(f"cannot write {path}: OpenCV has no mp4v encoder here or the folder is not writable")
                    writer.write(cv2.cvtColor(_even(img, shape), cv2.COLOR_RGB2BGR))
        finally:
            if writer is not None:
                writer.release()
    return len(frames)


def parse_frames(spec: str, length: int) -> list[int]:
    """'a:b' (stop exclusive, either end may be left out) -> frames a..b-1 of an episode of `length` frames."""
    try:
        a, sep, b = spec.partition(":")
        if not sep:
            raise ValueError
        start, stop = int(a) if a.strip() else 0, int(b) if b.strip() else length
    except ValueError:
        raise HodorError(f"--frames {spec!r} is not a range like 10:40 (stop exclusive; 10: or :40 also work)") from None
    if start >= stop:
        raise HodorError(f"--frames {spec} is empty: the stop (exclusive) must be greater than the start")
    if not 0 <= start < stop <= length:
        raise HodorError(f"--frames {spec} is out of range: the episode has {length} frames, so use a range within 0:{length}")
    return list(range(start, stop))


def inspect_tree(
    cache: Path, episode: int, frame: int | None = None, out: Path | None = None, video: Path | None = None,
    contact_sheet: bool = False, frames: str | None = None, count: int = 8, camera: str | None = None,
    dataset: str | None = None, fps: float | None = None,
) -> list[str]:
    """Draw what was asked (a frame or a contact sheet to `out`, a video to `video`); returns one line per file."""
    if out is None and video is None:
        raise HodorError("nothing to write: pass --out tree.png (one frame, or a contact sheet with --sheet) and/or --video out.mp4")
    if out is not None and out.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise HodorError(f"--out {out} must end in .png or .jpg")
    if video is not None and video.suffix.lower() != ".mp4":
        raise HodorError(f"--video {video} must end in .mp4")
    if out is not None and not contact_sheet and frame is None:
        raise HodorError("--frame F is required for a single-frame picture (or pass --sheet for a contact sheet)")
    if count < 1:
        raise HodorError(f"--count {count} must be at least 1")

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
        h, w = write_png(out, sheet(painter, picks, images))
        written.append(f"wrote {out} ({w}x{h}): contact sheet of episode {episode}, frames {', '.join(map(str, picks))}")
    elif out is not None:
        painter = FramePainter(view, slots)
        images = {cam: source.frames(cam, [frame])[0] for cam in cameras}
        h, w = write_png(out, painter.frame(frame, images))
        written.append(f"wrote {out} ({w}x{h}): episode {episode}, frame {frame}")
    if video is not None:
        rate = fps or float((view.attrs.get("dataset") or {}).get("fps") or 10)
        n = write_video(video, FramePainter(view, slots), source, run, rate)
        written.append(f"wrote {video}: episode {episode}, frames {run[0]}:{run[-1] + 1} ({n} frames at {rate:g} fps)")
    if not view.for_results:
        written.append(f"note: {NOT_A_RESULT} (preset {view.attrs.get('preset')})")
    return written
