"""Hand-annotated first-frame boxes (`--boxes FILE`), the paper's simulated setting.

The file is JSON: episode index (or "*" for every episode) -> camera key (or "*") -> entity -> box
[x0, y0, x1, y1] as fractions of the frame's width and height. The most specific entry wins; an entity
without a box is not found on that episode's first frame (an invalid slot).

    {"*": {"observation.images.top": {"red block": [0.21, 0.40, 0.30, 0.52]}},
     "3": {"*": {"red block": [0.50, 0.41, 0.58, 0.50]}}}
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hodor_schemas import HodorError
from hodor_schemas.files import read_json


class BoxAnnotations:
    def __init__(self, table: dict):
        self.table = table

    @classmethod
    def load(cls, path: str | Path) -> "BoxAnnotations":
        path = Path(path)
        table = read_json(path, "pass --boxes a JSON file of first-frame boxes (its format: hodor_pre/boxes.py)")
        try:
            for ep, cams in table.items():
                for cam, boxes in (cams or {}).items():
                    for name, box in (boxes or {}).items():
                        if len(box) != 4 or not all(0 <= v <= 1 for v in box) or box[2] <= box[0] or box[3] <= box[1]:
                            raise HodorError(f"box of {name!r} (episode {ep}, camera {cam}) in {path} must be [x0, y0, x1, y1] fractions with x0 < x1, y0 < y1")
        except (AttributeError, TypeError):  # a list or a number where the format has an object or a box
            raise HodorError(f"boxes file {path} must map episode -> camera -> entity -> [x0, y0, x1, y1], with '*' for any episode or camera (see hodor_pre/boxes.py)") from None
        return cls(table)

    def boxes(self, episode: int, camera: str, entities: list[str], frame_size: tuple[int, int]) -> np.ndarray:
        """(K, 4) pixel boxes for the entities; NaN rows where the file has none."""
        h, w = frame_size
        found: dict[str, list[float]] = {}
        for ep_key in ("*", str(episode)):
            for cam_key in ("*", camera):
                found.update(self.table.get(ep_key, {}).get(cam_key, {}))
        out = np.full((len(entities), 4), np.nan, np.float32)
        for i, name in enumerate(entities):
            if name in found:
                out[i] = np.asarray(found[name], np.float32) * np.array([w, h, w, h], np.float32)
        return out
