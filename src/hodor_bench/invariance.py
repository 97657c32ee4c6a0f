"""Slot invariance (`hodor diagnose invariance`): how far each slot's feature moves when only distractors change.

The out-of-distribution scenes (`hodor_sim.scenes`) change only what the task does not need, so a slot of the
task object, or of one of its parts, whose feature moves between `ind` and such a scene lets the distractors
reach the policy through it. Here the same physics states, from seeded runs of the scripted expert or from a
recording's stored states, are rendered in `ind` and in each OoD scene and encoded by the same encoder (built
by `hodor_pre.pipeline.Pipeline` from precompute settings, as precompute and evaluation build it). A state
enters a scene as the scene would have it: the scene's poses of the other objects (the kettle's place, the
open doors) are added to its joint positions, and the scene's colours are the model's; the robot and the task
object stay exactly where they are. Per slot (the scene, the task object, each part slot) and scene, the
relative L2 change ||f_ood - f_ind|| / ||f_ind|| is summarised over the frames on which the slot is valid in
both renders.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hodor_pre import lerobot_io
from hodor_pre.precompute_config import PrecomputeConfig
from hodor_pre.source_types import EpisodeStart
from hodor_pre.pipeline import EntityPlan, Pipeline
from hodor_pre.simulators import STATE_KEY, find_recording
from hodor_schemas import HodorError, SlotTree

from hodor_sim.experts import make_expert
from hodor_sim.kitchen import ENV_ID, KitchenEnv
from hodor_sim.objects import TASK_TEXT
from hodor_sim.record import CAMERA_KEY
from hodor_sim.rendering import CameraConfig
from hodor_sim.kitchen_replay import KitchenReplay
from hodor_sim.scenes import SCENES

OOD_SCENES = tuple(s for s in SCENES if s != "ind")


@dataclass
class SlotChange:
    """One slot's relative feature change in one scene, over the frames valid in both renders."""

    mean: float | None
    max: float | None
    frames: int


@dataclass
class InvarianceReport:
    task: str
    source: str
    """`expert` (seeded expert runs) or the recording's path."""
    frames: int
    config: dict
    """The encoder's precompute settings (`PrecomputeConfig.to_dict`)."""
    slots: list[str]
    changes: dict[str, dict[str, SlotChange]] = field(default_factory=dict)
    """scene -> slot -> change."""
    ms_per_frame: dict[str, float] = field(default_factory=dict)
    """Encoding time per frame by encoder stage (mask rendering, backbone, parts, slot features), and in all."""


def check_ood_scenes(scenes: tuple[str, ...]) -> tuple[str, ...]:
    """`scenes` if each is an OoD scene, else a one-line HodorError listing them."""
    unknown = [s for s in scenes if s not in OOD_SCENES]
    if unknown:
        raise HodorError(f"unknown scene {unknown[0]!r}: choose among {', '.join(OOD_SCENES)}")
    return scenes


def expert_states(task: str, starts: int, frames: int, seed: int) -> list[np.ndarray]:
    """Physics states of `starts` expert episodes in `ind` (seeds seed, seed + 1, ...): per start (frames, S)
    float64, evenly spaced from the first state to the last (the success or the step cap)."""
    env = KitchenEnv(task=task, render=False)
    expert = make_expert(task, env)
    episodes = []
    try:
        for k in range(starts):
            obs = env.reset(seed + k)
            expert.reset()
            states = [env.sim_state()]
            while True:
                obs, _, success, info = env.step(expert.act(obs))
                states.append(env.sim_state())
                if success or info["truncated"]:
                    break
            episodes.append(np.stack(states)[np.linspace(0, len(states) - 1, frames).round().astype(int)])
    finally:
        env.close()
    return episodes


def recording_states(dataset: str, episodes: list[int] | None, frames: int) -> tuple[dict, list[np.ndarray]]:
    """A `hodor sim record` recording's simulator record and, per episode, `frames` of its stored states
    (frames, S), evenly spaced over the episode."""
    record = find_recording(dataset)
    if record is None or record.get("env") != ENV_ID:
        raise HodorError(f"{dataset} is not a kitchen recording (hodor sim record): it stores no physics states to re-render")
    src = lerobot_io.open_lerobot(dataset, None, episodes, None)
    out = []
    for ep in src.episodes:
        states = lerobot_io.read_column(src, ep, STATE_KEY)  # (T, S) float64
        out.append(states[np.linspace(0, len(states) - 1, frames).round().astype(int)])
    return record, out


def expert_record(task: str, image_size: int) -> dict:
    """The simulator record of a recording of `task` with the default camera, for the expert's states."""
    return {"env": ENV_ID, "task": task, "camera_key": CAMERA_KEY, "camera": CameraConfig().as_dict(),
            "image_size": image_size, "versions": {}}


def scene_shift(task: str, scene: str) -> np.ndarray:
    """(nq,) what `scene` adds to the joint positions of `ind`: the other objects' poses (zero for colours)."""
    qpos = []
    for name in ("ind", scene):
        env = KitchenEnv(task=task, scene=name, render=False, init_noise=0.0)
        env.reset(0)
        qpos.append(env.data.qpos.copy())
        env.close()
    return qpos[1] - qpos[0]


def encode_scene(cfg: PrecomputeConfig, record: dict, scene: str, episodes: list[np.ndarray]) -> tuple[SlotTree, dict[str, float]]:
    """Render the states (per episode (T, S)) in `scene` and encode them: the trees of all frames, stacked, and
    encoding seconds by stage (rendering the camera frames not included)."""
    task = record["task"]
    replay = KitchenReplay({**record, "scene": scene})
    pipeline = Pipeline(cfg, EntityPlan([task], {}, "task"), replay)
    shift = scene_shift(task, scene)
    frames = replay.frames()
    trees = []
    pipeline.timer.seconds.clear()  # model loading is not encoding
    for states in episodes:
        states = states.copy()
        states[:, : len(shift)] += shift  # a physics state starts with qpos (mjSTATE_PHYSICS)
        images = np.stack([frames.render(s) for s in states])  # (T, H, W, 3) uint8
        start = EpisodeStart(task=TASK_TEXT[task], active=np.ones(1, bool))
        with pipeline.timer("all"):
            episode = pipeline.encoder.encode_episode(images, start, [{STATE_KEY: s} for s in states], cfg.batch_size)
        trees += [episode.frame(t) for t in range(len(states))]
    return SlotTree.stack(trees), dict(pipeline.timer.seconds)


def _relative(ind: np.ndarray, ood: np.ndarray) -> np.ndarray:
    """(T, D), (T, D) -> (T,) ||ood - ind|| / ||ind||."""
    return np.linalg.norm(ood - ind, axis=-1) / np.maximum(np.linalg.norm(ind, axis=-1), 1e-12)


def slot_changes(ind: SlotTree, ood: SlotTree, task: str) -> dict[str, SlotChange]:
    """Per slot, the relative change over the frames on which it is valid in both trees (one object: the task's)."""
    rows = {"scene": (_relative(ind.scene_feature, ood.scene_feature), np.ones(len(ind.scene_feature), bool))}
    rows[task] = (_relative(ind.object_feature[:, 0], ood.object_feature[:, 0]), ind.object_valid[:, 0] & ood.object_valid[:, 0])
    for j in range(ind.part_feature.shape[1]):
        both = ind.part_valid[:, j] & ood.part_valid[:, j]
        rows[f"part {j + 1}"] = (_relative(ind.part_feature[:, j], ood.part_feature[:, j]), both)
    out = {}
    for slot, (change, valid) in rows.items():
        kept = change[valid]
        out[slot] = SlotChange(float(kept.mean()) if len(kept) else None, float(kept.max()) if len(kept) else None, int(len(kept)))
    return out


def run_invariance(cfg: PrecomputeConfig, record: dict, episodes: list[np.ndarray], scenes: tuple[str, ...] = OOD_SCENES,
                   source: str = "expert") -> InvarianceReport:
    """Encode the states in `ind` and in each scene of `scenes` and compare the slots (see the module docstring)."""
    if cfg.masks != "simulator":
        raise HodorError("the invariance diagnostic compares slots of exact masks: use the offline preset (simulator masks)")
    check_ood_scenes(scenes)
    task = record["task"]
    ind, seconds = encode_scene(cfg, record, "ind", episodes)
    n = len(ind.scene_feature)
    report = InvarianceReport(task=task, source=source, frames=n, config=cfg.to_dict(), slots=[])
    report.ms_per_frame = {stage: 1000 * s / n for stage, s in seconds.items()}
    for scene in scenes:
        ood, _ = encode_scene(cfg, record, scene, episodes)
        report.changes[scene] = slot_changes(ind, ood, task)
    report.slots = list(next(iter(report.changes.values()))) if report.changes else []
    return report


def _side(size: int | list[int]) -> str:
    """The input size as the settings give it: one side (the short one), or h x w."""
    return str(size) if isinstance(size, int) else "x".join(map(str, dict.fromkeys(size)))


def format_report(report: InvarianceReport) -> str:
    """The table: one row per slot, one column per scene, mean / max relative change in percent (n frames)."""
    scenes = list(report.changes)
    cell = lambda c: "-" if c.mean is None else f"{100 * c.mean:5.1f} / {100 * c.max:5.1f} ({c.frames})"  # noqa: E731
    width = max(len(s) for s in report.slots + ["slot"])
    lines = [f"{report.task}: relative L2 change of each slot's feature, ood vs ind, % mean / max (frames valid in both), "
             f"{report.frames} frames, slot features {report.config['slot_features']}, input {_side(report.config['input_size'])}"]
    lines.append("  ".join([f"{'slot':<{width}}", *(f"{s:>22}" for s in scenes)]))
    for slot in report.slots:
        lines.append("  ".join([f"{slot:<{width}}", *(f"{cell(report.changes[s][slot]):>22}" for s in scenes)]))
    lines.append("encoding ms per frame: " + ", ".join(f"{k} {v:.1f}" for k, v in report.ms_per_frame.items()))
    return "\n".join(lines)
