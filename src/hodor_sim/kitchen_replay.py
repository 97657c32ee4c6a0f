"""The kitchen as a replay for the encoder (`hodor_pre.simulators.Replay`): frames and masks of stored states.

Registered as the `hodor.simulators` entry point `FrankaKitchen-v1` (pyproject.toml), the name every kitchen
recording gives as its `env`, so that precompute and the online encoder find it without importing this
package. `read_recording` only reads a JSON file: finding out whether a dataset is a kitchen recording must not
cost a MuJoCo import, so the kitchen modules are imported when a replay is built.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from . import SIM_META


class KitchenReplay:
    def __init__(self, record: dict[str, Any]):
        """record: the recording's `meta/hodor_sim.json` (task, camera, image size, versions); an added `scene`
        (which recordings never hold: they are made in `ind`) renders their states in that scene's colours."""
        # Imported here: the encoder loads this class as an entry point (hodor_pre.simulators) just to ask for a
        # recording's metadata, which needs no MuJoCo.
        from .kitchen import KitchenEnv
        from .objects import KITCHEN_OBJECTS
        from .rendering import CameraConfig

        self.record = record
        self.camera_key: str = record["camera_key"]
        self.provenance = {"id": "mujoco-segmentation", "env": record["env"], **record["versions"]}
        self._objects = list(KITCHEN_OBJECTS)
        self._camera = CameraConfig.from_dict(record["camera"])
        self._size = int(record["image_size"])
        # Only the model is needed, to render states.
        self._model = KitchenEnv(task=record["task"], scene=record.get("scene", "ind"), render=False).model

    @classmethod
    def read_recording(cls, root: Path) -> dict[str, Any] | None:
        path = Path(root) / SIM_META
        return json.loads(path.read_text()) if path.is_file() else None

    def all_objects(self) -> list[str]:
        return list(self._objects)

    def frames(self):
        from .objects import KitchenFrames  # MuJoCo only when rendering (see __init__)

        return KitchenFrames(self._model, self._camera, self._size)

    def masks(self, entities: list[str]):
        from .objects import KitchenMasks  # MuJoCo only when rendering (see __init__)

        return KitchenMasks(self._model, entities, self._camera, self._size)
