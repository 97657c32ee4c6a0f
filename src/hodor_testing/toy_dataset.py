"""A small generated LeRobot dataset: coloured blocks and a bowl on a table, seen by two cameras.

It exists for tests and for the `tiny-random` plumbing run: it has what real datasets have (a video
camera and an image camera, unequal episodes, 7-d state and action, task text) and is written with
LeRobot's own `LeRobotDataset.create`, so it opens like any other LeRobot dataset. Its pictures are
drawn shapes, so nothing learned from it means anything.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from hodor_pre.lerobot_io import quiet_video_logs, save_episode

COLOURS = {"red": (220, 40, 40), "blue": (40, 70, 220), "green": (40, 170, 60), "yellow": (230, 200, 40)}


@dataclass(frozen=True)
class ToyDatasetConfig:
    """Shape of the generated dataset."""

    episode_lengths: tuple[int, ...] = (12, 9, 15)
    """Frames per episode; unequal on purpose."""
    image_size: int = 64
    """Square frame size of the video camera, and of the image camera unless `image_camera_size` is set."""
    image_camera_size: int = 0
    """Square frame size of the image camera; 0 means `image_size` (cameras of unequal sizes, as real rigs have)."""
    fps: int = 10
    seed: int = 0
    """Seeds object placement and motion."""
    video_camera: str = "observation.images.top"
    """Stored as an mp4 video."""
    image_camera: str = "observation.images.wrist"
    """Stored as PNG images inside the parquet files."""
    tasks: tuple[str, ...] = (
        "pick up the red block and place it in the blue bowl",
        "put the green block in the blue bowl",
    )

    def __post_init__(self) -> None:
        if not self.episode_lengths or min(self.episode_lengths) < 2:
            raise ValueError("every episode needs at least two frames")
        if self.image_size < 32 or 0 < self.image_camera_size < 32:
            raise ValueError("image_size and image_camera_size must be at least 32")


def draw_scene(size: int, block: np.ndarray, bowl: np.ndarray, colour: tuple[int, int, int], zoom: float) -> np.ndarray:
    """One frame: table texture, a bowl (ellipse) and a block (square), positions in [0, 1]."""
    ys, xs = np.mgrid[0:size, 0:size]
    table = (120 + 25 * np.sin(xs / 3.0) * np.cos(ys / 5.0)).astype(np.uint8)
    img = np.stack([table, table - 20, table - 45], axis=-1)
    c = lambda p: (int(p[0] * size), int(p[1] * size))  # noqa: E731
    r = max(3, int(size * 0.16 * zoom))
    cv2.ellipse(img, c(bowl), (r, int(r * 0.7)), 0, 0, 360, COLOURS["blue"], -1)
    cv2.ellipse(img, c(bowl), (max(1, r - 3), max(1, int(r * 0.7) - 3)), 0, 0, 360, (20, 40, 140), -1)
    h = max(2, int(size * 0.07 * zoom))
    x, y = c(block)
    cv2.rectangle(img, (x - h, y - h), (x + h, y + h), colour, -1)
    return img


def write_toy_dataset(root: str | Path, config: ToyDatasetConfig = ToyDatasetConfig(), repo_id: str = "hodor/toy") -> Path:
    """Write the dataset to `root` (which must not exist) and return it."""
    quiet_video_logs()
    root = Path(root)
    s, w = config.image_size, config.image_camera_size or config.image_size
    features = {
        config.video_camera: {"dtype": "video", "shape": (s, s, 3), "names": ["height", "width", "channels"]},
        config.image_camera: {"dtype": "image", "shape": (w, w, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (7,), "names": [f"joint_{i}" for i in range(7)]},
        "action": {"dtype": "float32", "shape": (7,), "names": [f"joint_{i}" for i in range(7)]},
    }
    ds = LeRobotDataset.create(repo_id, fps=config.fps, features=features, root=root, use_videos=True)
    rng = np.random.default_rng(config.seed)
    for ep, length in enumerate(config.episode_lengths):
        task = config.tasks[ep % len(config.tasks)]
        colour = COLOURS["red"] if "red" in task else COLOURS["green"]
        start, bowl = rng.uniform(0.2, 0.45, 2), rng.uniform(0.6, 0.8, 2)
        state = rng.normal(0, 0.1, 7).astype(np.float32)
        for t in range(length):
            # The block slides from its start into the bowl, so it moves more than its own width.
            block = start + (bowl - start) * t / (length - 1)
            action = np.concatenate([bowl - block, rng.normal(0, 0.05, 5)]).astype(np.float32)
            ds.add_frame(
                {
                    config.video_camera: draw_scene(s, block, bowl, colour, 1.0),
                    config.image_camera: draw_scene(w, np.array([0.5, 0.5]) + (block - bowl) * 0.5, np.array([0.5, 0.5]), colour, 1.8),
                    "observation.state": state,
                    "action": action,
                    "task": task,
                }
            )
            state = state + 0.1 * action
        save_episode(ds)
    ds.finalize()
    return root
