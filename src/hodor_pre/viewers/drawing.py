"""Drawing primitives of the viewers: colours, the font, a `Canvas` that queues its text, and mask, box and
outline helpers.

Shapes are drawn with OpenCV on numpy arrays, vectorised; text is drawn last, in one Pillow pass per
picture, in DejaVu Sans Mono (shipped with matplotlib) so that labels are crisp and the tree's columns
line up.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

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
"""Pixels between and around the panels of a picture."""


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


def ink_on(colour) -> tuple[int, int, int]:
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


def pixel_box(box: np.ndarray, size: tuple[int, int]) -> tuple[tuple[int, int], tuple[int, int]]:
    H, W = size
    x0, y0, x1, y1 = np.asarray(box, np.float64) * [W, H, W, H]
    return (int(round(x0)), int(round(y0))), (int(round(x1)) - 1, int(round(y1)) - 1)


def dashed_rectangle(img: np.ndarray, p0, p1, colour, thickness: int = 2, dash: int = 8) -> None:
    (x0, y0), (x1, y1) = p0, p1
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
    for (ax, ay), (bx, by) in zip(corners, corners[1:]):
        n = max(abs(bx - ax), abs(by - ay), 1)
        at = lambda s: (ax + (bx - ax) * s // n, ay + (by - ay) * s // n)  # noqa: E731
        for s in range(0, n, 2 * dash):
            cv2.line(img, at(s), at(min(s + dash, n)), colour, thickness)


def outline(img: np.ndarray, mask: np.ndarray, colour, thickness: int) -> None:
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(img, contours, -1, colour, thickness)


def wrapped(text: str, width: int) -> list[str]:
    """`text` broken into lines at most `width` pixels wide, at spaces."""
    lines, line = [], ""
    for word in text.split():
        candidate = f"{line} {word}".strip()
        if line and text_width(candidate) > width:
            lines.append(line)
            line = word
        else:
            line = candidate
    return lines + [line] if line else lines


def truncate(text: str, width: int, bold: bool = False) -> str:
    """`text` cut to fit `width` pixels, ending in "..." when cut."""
    if text_width(text, bold) <= width:
        return text
    while text and text_width(text + "...", bold) > width:
        text = text[:-1]
    return text + "..."
