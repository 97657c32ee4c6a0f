"""The toolkit's one mp4 writer: RGB frames to an mp4 file, written under a temporary name and moved into place
only once complete (`hodor_schemas.files.atomic_path`). Inspect-tree videos and evaluation videos use it."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from hodor_schemas import HodorError
from hodor_schemas.files import atomic_path


def _padded(img: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """`img` on a black background of `shape`, top-left aligned (no copy when it already has that shape)."""
    if img.shape[:2] == shape:
        return np.ascontiguousarray(img)  # OpenCV refuses views with negative strides (flipped renders)
    out = np.zeros((*shape, 3), np.uint8)
    out[: img.shape[0], : img.shape[1]] = img
    return out


def write_mp4(path: str | Path, frames: Iterable[np.ndarray], fps: float) -> int:
    """Write `frames` ((H, W, 3) uint8 RGB, all of the first one's size) as an mp4v video at `fps`.

    Frames are padded with black at the bottom and right to an even height and width. `frames` may be a
    generator: they are encoded one at a time. Returns the number of frames written.
    """
    path = Path(path)
    writer, shape, count = None, None, 0
    with atomic_path(path) as tmp:
        try:
            for img in frames:
                if writer is None:
                    shape = (img.shape[0] + img.shape[0] % 2, img.shape[1] + img.shape[1] % 2)
                    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (shape[1], shape[0]))
                    if not writer.isOpened():
                        raise HodorError(f"cannot write {path}: OpenCV has no mp4v encoder here or the folder is not writable")
                writer.write(cv2.cvtColor(_padded(img, shape), cv2.COLOR_RGB2BGR))
                count += 1
        finally:
            if writer is not None:
                writer.release()
        if writer is None:
            raise ValueError(f"no frames to write to {path}")
    return count
