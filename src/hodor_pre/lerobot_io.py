"""Reading LeRobot datasets (format v3.0) with lerobot's own classes.

Metadata and the frame table come from `LeRobotDataset`; a camera stored as video is decoded once per
episode with lerobot's `decode_video_frames` (all of the episode's timestamps in one pass, not one
`__getitem__` per frame); a camera stored as images is read from the frame table's PNG column.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hodor_schemas import FrameData, HodorError
from hodor_schemas.errors import describe
from hodor_schemas.storage import HUB_ID

from .simulators import PRIVILEGED_KEY
from .scheduling import run_without_realtime

CONVERTER = "python -m lerobot.scripts.convert_dataset_v21_to_v30"


@dataclass
class LeRobotSource:
    """An opened dataset restricted to the selected episodes."""

    dataset: object  # lerobot.datasets.lerobot_dataset.LeRobotDataset
    repo_id: str
    root: Path
    episodes: list[int]
    cameras: list[str]

    @property
    def meta(self):
        return self.dataset.meta

    @property
    def fps(self) -> int:
        return int(self.meta.fps)

    def describe(self) -> dict:
        return {"repo_id": self.repo_id, "root": str(self.root.resolve()), "fps": self.fps, "codebase_version": self.meta.info.codebase_version}


def quiet_video_logs() -> None:
    """Silence what lerobot's dependencies print on every episode, so progress bars and errors stay readable."""
    import av
    import datasets

    # lerobot hands libav's log back to FFmpeg's own printer after each encode, which prints the mp4
    # muxer's notes ("Starting second pass: moving the moov atom ...") on every episode; errors still show.
    av.logging.set_libav_level(av.logging.ERROR)
    # lerobot logs a long traceback when torchcodec cannot load FFmpeg, then falls back to PyAV, which works.
    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    os.environ.setdefault("SVT_LOG", "1")  # the AV1 encoder prints its whole configuration per episode
    datasets.disable_progress_bars()


def save_episode(dataset) -> None:
    """`dataset.save_episode()`, its video encode never real-time (hodor_pre.scheduling: run as root, lerobot's
    AV1 encoder would make the encoding threads SCHED_FIFO). Every recording path saves its episodes here."""
    run_without_realtime(dataset.save_episode)


def _check_local(root: Path) -> None:
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise HodorError(f"{root} is not a LeRobot dataset (no meta/info.json): point `dataset` at a dataset folder")
    try:
        version = json.loads(info_path.read_text())["codebase_version"]
    except (ValueError, KeyError, TypeError):  # not JSON (JSONDecodeError, UnicodeDecodeError), or no such key
        raise HodorError(f"{info_path} is not a valid LeRobot info.json (no codebase_version): point `dataset` at a LeRobot dataset folder") from None
    if not str(version).startswith("v3"):
        raise HodorError(
            f"{root} is a LeRobot {version} dataset; hodor reads v3.0: convert it with "
            f"`{CONVERTER} --repo-id <repo_id> --root {root}` (lerobot's converter)"
        )


def dataset_root(dataset: str, root: str | Path | None) -> Path:
    """The local folder of `dataset`: the folder itself, or for a hub repo id `root`, by default LeRobot's own
    place for it (HF_LEROBOT_HOME/<repo_id>, where lerobot's dataset classes fetch it to)."""
    path = Path(dataset)
    if path.exists():
        return path
    if not HUB_ID.fullmatch(dataset):
        raise HodorError(f"dataset {dataset!r} does not exist: pass a LeRobot dataset folder, or a hub repo id user/name")
    if root is not None:
        return Path(root)
    from lerobot.utils.constants import HF_LEROBOT_HOME

    return Path(HF_LEROBOT_HOME) / dataset


def open_lerobot(dataset: str, root: str | Path | None, episodes: list[int] | None, cameras: list[str] | None) -> LeRobotSource:
    """Open a local dataset folder, or a hub repo id whose files are (or can be fetched) under `root`."""
    quiet_video_logs()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    root_path = dataset_root(dataset, root)
    if Path(dataset).exists():
        if not root_path.is_dir():
            raise HodorError(f"{root_path} is a file, not a LeRobot dataset folder")
        _check_local(root_path)
        repo_id = f"local/{root_path.resolve().name}"
    else:
        repo_id = dataset
        if (root_path / "meta" / "info.json").exists():
            _check_local(root_path)
    meta = _lerobot(dataset, lambda: LeRobotDatasetMetadata(repo_id, root=root_path))

    available = list(range(meta.total_episodes))
    if episodes is None:
        episodes = available
    bad = sorted(set(episodes) - set(available))
    if bad:
        raise HodorError(f"episodes {bad} are not in {dataset} (it has episodes 0-{meta.total_episodes - 1})")
    if not episodes:
        raise HodorError(f"`episodes` selects no episode: name one or more of {dataset}'s episodes 0-{meta.total_episodes - 1}, like 0,2,5-7")
    all_cameras = list(meta.camera_keys)
    if not all_cameras:
        raise HodorError(f"{dataset} has no camera features (observation.images.*)")
    cameras = cameras or all_cameras
    unknown = [c for c in cameras if c not in all_cameras]
    if unknown:
        raise HodorError(f"unknown camera {unknown[0]!r}: {dataset} has cameras {', '.join(all_cameras)}")
    if "action" not in meta.features:
        raise HodorError(f"{dataset} has no `action` feature: a behaviour-cloning cache needs actions")
    ds = _lerobot(dataset, lambda: LeRobotDataset(repo_id, root=root_path, episodes=episodes, video_backend="pyav"))
    return LeRobotSource(dataset=ds, repo_id=repo_id, root=root_path, episodes=episodes, cameras=cameras)


def _lerobot(dataset: str, open_with):
    """`open_with()`, a lerobot call that reads (or fetches) the dataset, with its failures as one-line errors:
    damaged or missing files, a hub that cannot be reached, a repo id that does not exist."""
    try:
        return open_with()
    except HodorError:
        raise
    except Exception as exc:
        raise HodorError(
            f"cannot open dataset {dataset!r} ({describe(exc)}): check that it is a complete LeRobot v3.0 dataset "
            "(for a hub repo id, that it exists and the hub is reachable)"
        ) from None


def episode_task(src: LeRobotSource, episode: int) -> str:
    """The episode's task text ('' when it has none); several tasks are joined with '; '."""
    tasks = src.meta.episodes[episode].get("tasks") or []
    return "; ".join(t for t in tasks if t)


def read_frame_table(src: LeRobotSource) -> FrameData:
    """Frame-level arrays of the selected episodes, in dataset order."""
    hf = src.dataset.hf_dataset
    optional = [key for key in ("observation.state", PRIVILEGED_KEY) if key in hf.column_names]
    table = hf.select_columns(["episode_index", "frame_index", "timestamp", "action", *optional]).with_format("numpy")[:]
    action = np.asarray(table["action"], np.float32).reshape(len(table["action"]), -1)

    def column(key: str) -> np.ndarray:  # (T, n), n = 0 for a column the dataset lacks
        return np.asarray(table[key], np.float32).reshape(len(action), -1) if key in optional else np.zeros((len(action), 0), np.float32)

    return FrameData(
        episode_index=np.asarray(table["episode_index"], np.int64),
        frame_index=np.asarray(table["frame_index"], np.int64),
        timestamp=np.asarray(table["timestamp"], np.float32),
        action=action,
        state=column("observation.state"),
        privileged=column(PRIVILEGED_KEY),
    )


def check_finite(frames: FrameData, dataset: str) -> None:
    """A one-line HodorError naming the first frame whose action, state or privileged state is NaN or infinite:
    such a frame would be written into the cache and its statistics, and trained on."""
    for name, column in (("action", "action"), ("state", "observation.state"), ("privileged", PRIVILEGED_KEY)):
        bad = ~np.isfinite(getattr(frames, name)).all(1)  # (T,)
        if bad.any():
            row = int(np.argmax(bad))
            episode, frame = int(frames.episode_index[row]), int(frames.frame_index[row])
            raise HodorError(f"{dataset}: episode {episode} frame {frame} has a non-finite {column} (NaN or inf): repair "
                             f"the dataset, or leave the episode out with `episodes`")


def read_column(src: LeRobotSource, episode: int, column: str) -> np.ndarray:
    """One episode's values of a numeric column at its stored precision: (T, ...) (float64 stays float64)."""
    if column not in src.dataset.hf_dataset.column_names:
        raise HodorError(f"{src.repo_id} has no {column!r} feature")
    start, stop = dataset_rows(src, episode)
    dtype = np.dtype(src.meta.features[column]["dtype"])
    # datasets' numpy formatter casts floats to float32 unless told otherwise.
    return src.dataset.hf_dataset.select_columns([column]).with_format("numpy", dtype=dtype)[start:stop][column]


def dataset_rows(src: LeRobotSource, episode: int) -> tuple[int, int]:
    """Row range of an episode in the (episode-filtered) frame table."""
    ep = src.meta.episodes[episode]
    lengths = {e: src.meta.episodes[e]["length"] for e in src.episodes}
    start = sum(lengths[e] for e in src.episodes if e < episode)
    return start, start + int(ep["length"])


def decode_frames(src: LeRobotSource, episode: int, camera: str, timestamps: np.ndarray) -> np.ndarray:
    """The episode's frames at `timestamps` (seconds from the episode's start) for one camera: (N, H, W, 3) uint8."""
    if camera in src.meta.video_keys:
        from lerobot.datasets.video_utils import decode_video_frames

        ep = src.meta.episodes[episode]
        offset = ep[f"videos/{camera}/from_timestamp"]
        path = src.root / src.meta.get_video_file_path(episode, camera)
        try:
            frames = decode_video_frames(path, [offset + float(t) for t in timestamps], src.dataset.tolerance_s, backend="pyav", return_uint8=True)
        except Exception as exc:
            raise HodorError(
                f"the {camera} video of episode {episode} ({path.name}) cannot be decoded "
                f"({describe(exc, 120)}): re-encode or re-record that episode"
            ) from None
        return frames.permute(0, 2, 3, 1).numpy()
    start, stop = dataset_rows(src, episode)
    table = src.dataset.hf_dataset.select_columns(["timestamp"]).with_format("numpy")[start:stop]["timestamp"]
    rows = np.abs(np.asarray(table)[None, :] - np.asarray(timestamps)[:, None]).argmin(1)  # nearest frame per query
    images = src.dataset.hf_dataset.select_columns([camera]).with_format("numpy")[(start + rows).tolist()][camera]
    return np.asarray(images, np.uint8)
