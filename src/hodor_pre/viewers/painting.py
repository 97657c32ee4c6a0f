"""Painting slot trees: one camera's overlay (masks, boxes, names, part outlines, the scene box) beside its
tree column (scene -> objects -> parts, with box, mask area and feature norm), under a header naming what
is drawn and over a legend explaining the marks.

`EpisodeSlots` holds one episode's slot data and says per slot whether it is valid, lost or not expected;
`FramePainter` draws a frame of the episode from it, and `sheet` a contact sheet of several.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from hodor_schemas import SlotTree, read_tree

from .cache_summary import NOT_A_RESULT, CacheView
from .drawing import (
    ALPHA, BANNER, BG, DIM, PAD, WARN, WHITE, Canvas, dashed_rectangle, fit_size, font, ink_on, line_height,
    object_colour, outline, part_shade, pixel_box, resize_mask, text_width, truncate, wrapped,
)

FRAME_FIT = (384, 960)
"""A single frame or video is drawn with its longer side in this range: small frames upscaled, huge ones shrunk."""
SHEET_FIT = (256, 480)
"""The same for the tiles of a contact sheet."""
MARKS = (
    "filled: object mask, with its box and name; outline: a part, in a shade of its object's colour; "
    "dashed: last box of a lost object; white frame: the scene box."
)
TREE_KEY = "Tree: box x0 y0 x1 y1 as fractions of the frame, area = mask % of the frame, |f| = L2 norm of the slot feature."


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
            outline(img, resize_mask(tree.part_mask[p], size), part_shade(object_colour(k), j), thick)
    for k, m in masks.items():
        outline(img, m, object_colour(k), 1)
        cv2.rectangle(img, *pixel_box(tree.object_box[k], size), object_colour(k), thick)
    cv2.rectangle(img, *pixel_box(tree.scene_box, size), WHITE, 1)

    taken: list[tuple[int, int, int, int]] = []
    corner = 0  # lost objects never seen in this episode are listed down the top-left corner
    for k, state in enumerate(states):
        colour = object_colour(k)
        if state.valid:
            text, bg, ink, box = f"{k} {names[k]}", colour, ink_on(colour), tree.object_box[k]
        elif state.label == "lost":
            text, bg, ink, box = f"{k} {names[k]}: lost", BG, colour, state.last_box if state.last_seen >= 0 else None
            if box is not None:
                dashed_rectangle(img, *pixel_box(box, size), colour, thick)
        else:
            continue  # a slot no object was expected in says so in the tree, not on the picture
        if box is None:
            x, y = 4, 4 + corner * line_height()
            corner += 1
        else:
            (x, y), _ = pixel_box(box, size)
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



def draw_header(width: int, first: str, second: str, banner: str | None) -> Canvas:
    """Two lines naming what is drawn, under a red `banner` when there is one."""
    lh = line_height()
    canvas = Canvas.blank((3 if banner else 2) * lh + PAD, width)
    y = PAD // 2
    if banner:
        cv2.rectangle(canvas.img, (0, 0), (width - 1, lh + PAD // 2), BANNER, -1)
        canvas.text(PAD, y, truncate(banner, width - 2 * PAD, bold=True), WHITE, bold=True)
        y += lh + PAD // 2
    canvas.text(PAD, y, truncate(first, width - 2 * PAD, bold=True), bold=True)
    canvas.text(PAD, y + lh, truncate(second, width - 2 * PAD), DIM)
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
    text = wrapped(explain, width - 2 * PAD)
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
            grid.text(x, y, truncate(caption, tile_w), WARN if lost else DIM)
            grid.paste(draw_overlay(images[cam][i], slots.tree(cam, t), states, painter.names, painter.size[cam]), x, y + lh)
            y += lh + painter.size[cam][0]
    L = view.lengths[slots.pos]
    header = draw_header(
        width, f"{view.path.name}  episode {view.episodes[slots.pos]}  frames {', '.join(map(str, frames))} (of 0-{L - 1})",
        f"task: {view.task(slots.pos) or '(none)'}", painter.banner,
    )
    return stack([header, grid, draw_legend(width, painter.names, MARKS)], width)
