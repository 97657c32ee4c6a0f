"""Tracker diagnosis (`hodor diagnose tracker`): tracked masks against the simulator's exact masks.

A kitchen recording stores every frame's physics state, from which the simulator renders each object's exact
mask. Here a tracker starts from the true masks of each episode's first frame and is stepped through the
recording's frames (the dataset's decoded video, or frames re-rendered from the states); every tracked mask
is compared with the simulator's mask of that frame.

Per object, over the frames after the first on which the simulator shows it, pooled over episodes:
- `mean_iou`: mean IoU of the tracked mask (a frame on which the tracker reports the object invalid scores 0);
- `lost_fraction`: fraction of those frames on which the tracker reports it invalid;
- `last_iou`: IoU on each episode's last frame (where visible), averaged over episodes;
- `copy_mean_iou`, `copy_last_iou`: the same for the first frame's true mask copied to every frame. The camera
  is fixed, so only what moves (a door, a knob, the arm in front) separates a tracker from this reference;
- `hidden_invalid`: on frames where the simulator shows none of the object, the fraction on which the tracker
  reports it invalid (an occluded object should not keep a made-up mask).
Per-frame IoUs (None where hidden) and validities are kept per episode.
"""

from __future__ import annotations

import time
import typing
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import torch

from hodor_pre import lerobot_io
from hodor_pre.backbone import Backbone, load_backbone
from hodor_pre.precompute_config import TRACKERS, resolve_config
from hodor_pre.simulators import STATE_KEY, find_recording
from hodor_pre.source_types import FrameInput
from hodor_pre.stage_configs import TrackerConfig
from hodor_pre.trackers import Tracker, build_tracker
from hodor_pre.tracking import mask_iou
from hodor_schemas import HodorError

from hodor_sim.kitchen import ENV_ID
from hodor_sim.kitchen_replay import KitchenReplay
from hodor_sim.objects import KITCHEN_OBJECTS

FRAME_SOURCES = ("dataset", "render")


def tracker_for_diagnosis(name: str, settings: dict[str, Any], device: str) -> Tracker:
    """The tracker called `name` (`hodor_pre.trackers.build_tracker`) with `settings`: label propagation's
    `TrackerConfig` fields for `propagate`, the factory's keywords (sam2_model, precision, seed) otherwise;
    strings are converted to the field's type."""
    if name not in TRACKERS:
        raise HodorError(f"unknown tracker {name!r}: choose one of {', '.join(TRACKERS)}")
    if name == "propagate":
        tracker, _ = build_tracker(name, device, propagation=TrackerConfig(**_typed(name, settings, typing.get_type_hints(TrackerConfig))))
    else:
        tracker, _ = build_tracker(name, device, **_typed(name, settings, {"sam2_model": str, "precision": str, "seed": int}))
    return tracker


def _typed(tracker: str, settings: dict[str, Any], types: dict[str, type]) -> dict[str, Any]:
    """`settings` with string values converted to `types`; a one-line HodorError for an unknown or bad one."""
    out = {}
    for key, value in settings.items():
        if key not in types:
            raise HodorError(f"unknown setting {key!r} of tracker {tracker}: choose among {', '.join(types)}")
        try:
            out[key] = types[key](value) if isinstance(value, str) else value
        except ValueError:
            raise HodorError(f"tracker setting {key}={value!r} is not a {types[key].__name__}") from None
    return out


def parse_settings(items: list[str]) -> dict[str, str]:
    """['radius=6', 'topk=10'] -> {'radius': '6', 'topk': '10'}."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise HodorError(f"tracker setting {item!r} is not NAME=VALUE (for example radius=6)")
        out[key.strip()] = value.strip()
    return out


@dataclass
class Episode:
    """One recorded episode: its frames and the simulator's masks of the diagnosed objects."""

    index: int
    images: np.ndarray  # (T, H, W, 3) uint8
    truth: torch.Tensor  # (T, K, H, W) bool


def open_recording(dataset: str) -> dict:
    """The simulator record of a kitchen recording; a one-line HodorError for any other dataset."""
    record = find_recording(dataset)
    if record is None or record.get("env") != ENV_ID:
        raise HodorError(f"{dataset} is not a kitchen recording (hodor sim record): it stores no physics states to render true masks from")
    return record


def resolve_objects(record: dict, objects: list[str] | None) -> list[str]:
    """The diagnosed objects: the recording's task object (None), every kitchen object (['all']), or those named."""
    if objects is None:
        return [record["task"]]
    if objects == ["all"]:
        return list(KITCHEN_OBJECTS)
    unknown = [o for o in objects if o not in KITCHEN_OBJECTS]
    if unknown:
        raise HodorError(f"unknown object {unknown[0]!r}: choose among {', '.join(KITCHEN_OBJECTS)}, or all")
    return list(dict.fromkeys(objects))


def load_episodes(dataset: str, record: dict, objects: list[str], frames: str = "dataset",
                  episodes: list[int] | None = None) -> list[Episode]:
    """Every selected episode's frames (`dataset`: decoded from the recording; `render`: rendered from its states)
    and the simulator's masks of `objects` on each."""
    if frames not in FRAME_SOURCES:
        raise HodorError(f"frames must be one of {', '.join(FRAME_SOURCES)}, not {frames!r}")
    replay = KitchenReplay(record)
    src = lerobot_io.open_lerobot(dataset, None, episodes, [replay.camera_key])
    table = lerobot_io.read_frame_table(src)
    masks, renderer = replay.masks(objects), replay.frames() if frames == "render" else None
    out = []
    try:
        for ep in src.episodes:
            states = lerobot_io.read_column(src, ep, STATE_KEY)  # (T, S) float64
            if renderer is None:
                images = lerobot_io.decode_frames(src, ep, replay.camera_key, table.timestamp[table.episode_index == ep])
            else:
                images = np.stack([renderer.render(s) for s in states])
            truth = torch.from_numpy(np.stack([masks.render(s)[0] for s in states]))  # (T, K, H, W)
            out.append(Episode(ep, images, truth))
    finally:
        masks.close()
    return out


def encode(backbone: Backbone, images: np.ndarray, batch_size: int = 16) -> list[FrameInput]:
    """Frames (T, H, W, 3) uint8 -> one FrameInput per frame, with the backbone's patch grid."""
    patches = torch.cat([backbone(images[i : i + batch_size]).patches for i in range(0, len(images), batch_size)])
    return [FrameInput(image=image, patches=grid) for image, grid in zip(images, patches)]


def track(tracker, frames: list[FrameInput], first: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Start the tracker from true first-frame masks (K, H, W) and step it through the other frames:
    masks (T - 1, K, H, W) bool and valid (T - 1, K) bool."""
    tracker.reset(frames[0], first, first.flatten(1).any(1))
    masks, valid = zip(*(tracker.step(frame) for frame in frames[1:]))
    return torch.stack(masks), torch.stack(valid)


def frame_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU of corresponding masks, (T, K, H, W) x (T, K, H, W) -> (T, K)."""
    return torch.stack([mask_iou(x, y).diagonal() for x, y in zip(a, b)])


@dataclass
class ObjectResult:
    """One object's scores over the frames after each episode's first (see the module docstring)."""

    episodes: int = 0
    visible_frames: int = 0
    hidden_frames: int = 0
    mean_iou: float | None = None
    lost_fraction: float | None = None
    last_iou: float | None = None
    copy_mean_iou: float | None = None
    copy_last_iou: float | None = None
    hidden_invalid: float | None = None
    iou: list[list[float | None]] = field(default_factory=list)
    """Per episode, per frame after the first: the tracked mask's IoU, None where the object is hidden."""
    copy_iou: list[list[float | None]] = field(default_factory=list)
    """The same for the copied first mask."""
    valid: list[list[bool]] = field(default_factory=list)
    """Per episode, per frame after the first: whether the tracker reports the object."""

    def add(self, iou: torch.Tensor, copy: torch.Tensor, valid: torch.Tensor, visible: torch.Tensor) -> None:
        """One episode's frames after the first, each (T - 1,)."""
        self.episodes += 1
        self.iou.append([float(x) if v else None for x, v in zip(iou, visible)])
        self.copy_iou.append([float(x) if v else None for x, v in zip(copy, visible)])
        self.valid.append(valid.tolist())

    def summarise(self) -> None:
        """Fill the pooled scores from the per-frame lists."""
        mean = lambda xs: float(np.mean(xs)) if len(xs) else None  # noqa: E731
        seen = [(i, c, v) for ious, copies, valid in zip(self.iou, self.copy_iou, self.valid)
                for i, c, v in zip(ious, copies, valid) if i is not None]
        hidden = [v for ious, valid in zip(self.iou, self.valid) for i, v in zip(ious, valid) if i is None]
        self.visible_frames, self.hidden_frames = len(seen), len(hidden)
        self.mean_iou = mean([i for i, _, _ in seen])
        self.copy_mean_iou = mean([c for _, c, _ in seen])
        self.lost_fraction = mean([not v for _, _, v in seen])
        self.hidden_invalid = mean([not v for v in hidden])
        self.last_iou = mean([ious[-1] for ious in self.iou if ious and ious[-1] is not None])
        self.copy_last_iou = mean([c[-1] for c in self.copy_iou if c and c[-1] is not None])


def score_episode(results: dict[str, ObjectResult], objects: list[str], truth: torch.Tensor,
                  masks: torch.Tensor, valid: torch.Tensor) -> None:
    """Add one episode's tracked masks (T - 1, K, H, W) and validity (T - 1, K), against its true masks
    (T, K, H, W), to the results of the objects visible on its first frame."""
    later = truth[1:]
    visible = later.flatten(2).any(2)  # (T - 1, K)
    iou = frame_iou(masks, later) * valid  # an invalid slot has no mask: IoU 0 where the object shows
    copy = frame_iou(truth[:1].expand_as(later), later)
    for k in truth[0].flatten(1).any(1).nonzero().flatten().tolist():
        results.setdefault(objects[k], ObjectResult()).add(iou[:, k], copy[:, k], valid[:, k], visible[:, k])


@dataclass
class TrackerReport:
    dataset: str
    task: str
    tracker: str
    settings: dict[str, Any]
    backbone: str
    input_size: int | list[int]
    """One side (the short side of the frames) or (h, w), as `PrecomputeConfig.input_size`."""
    frames: str
    episodes: list[int]
    objects: dict[str, ObjectResult]
    """Objects visible on the first frame of at least one episode, in kitchen order."""
    ms_per_frame: dict[str, float]
    """Wall time per tracked frame: backbone features, tracking."""


def diagnose_tracker(
    dataset: str, tracker: str = "propagate", settings: dict[str, Any] | None = None, objects: list[str] | None = None,
    backbone: str | None = None, input_size: int | tuple[int, int] | None = None, frames: str = "dataset",
    episodes: list[int] | None = None, device: str = "cpu", batch_size: int = 16, progress: Callable[[int], None] | None = None,
) -> TrackerReport:
    """Track the objects of every episode of a kitchen recording from their true first masks and score them.
    The backbone and its input size default to the `offline` preset's (the offline MobileNetV2)."""
    record = open_recording(dataset)
    names = resolve_objects(record, objects)
    settings = dict(settings or {})
    tracker_for_diagnosis(tracker, settings, device)  # bad settings fail before anything is loaded
    preset = resolve_config("offline", {"backbone": backbone, "input_size": input_size})
    model = load_backbone(preset.backbone, device, preset.input_size)
    results: dict[str, ObjectResult] = {}
    seconds = {"backbone": 0.0, "track": 0.0}
    n, loaded = 0, []
    for episode in load_episodes(dataset, record, names, frames, episodes):
        loaded.append(episode.index)
        start = time.perf_counter()
        inputs = encode(model, episode.images, batch_size)
        seconds["backbone"] += time.perf_counter() - start
        start = time.perf_counter()
        masks, valid = track(tracker_for_diagnosis(tracker, settings, device), inputs, episode.truth[0])
        seconds["track"] += time.perf_counter() - start
        n += len(inputs)
        score_episode(results, names, episode.truth, masks, valid)
        if progress is not None:
            progress(1)
    unseen = [name for name in (objects or []) if name != "all" and name not in results]
    if unseen:
        raise HodorError(f"{unseen[0]!r} is not visible on the first frame of any episode of {dataset}: there is nothing to track")
    for result in results.values():
        result.summarise()
    size = preset.input_size
    return TrackerReport(
        dataset=str(dataset), task=record["task"], tracker=tracker, settings=settings, backbone=preset.backbone,
        input_size=size if isinstance(size, int) else list(size), frames=frames, episodes=loaded,
        objects={name: results[name] for name in names if name in results},
        ms_per_frame={stage: 1000 * s / max(n, 1) for stage, s in seconds.items()},
    )


def format_report(report: TrackerReport) -> str:
    """One row per object: IoU and last-frame IoU of the tracker and of the copied first mask, lost fraction,
    and hidden frames reported invalid."""
    fmt = lambda x: "    -" if x is None else f"{x:5.3f}"  # noqa: E731
    width = max([len(name) for name in report.objects] + [len("object")])
    lines = [
        f"{report.task} ({report.dataset}): tracker {report.tracker}, {report.backbone} at {report.input_size}, "
        f"{report.frames} frames, {len(report.episodes)} episodes",
        f"{'object':<{width}}  frames    IoU   copy   lost   last  copy last  hidden->invalid",
    ]
    for name, r in report.objects.items():
        lines.append(
            f"{name:<{width}}  {r.visible_frames:>6}  {fmt(r.mean_iou)}  {fmt(r.copy_mean_iou)}  {fmt(r.lost_fraction)}  "
            f"{fmt(r.last_iou)}      {fmt(r.copy_last_iou)}  {fmt(r.hidden_invalid)} ({r.hidden_frames})"
        )
    lines.append("ms per frame: " + ", ".join(f"{k} {v:.1f}" for k, v in report.ms_per_frame.items()))
    return "\n".join(lines)
