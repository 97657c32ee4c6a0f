"""Precompute settings: one dataclass, filled from a preset and overridden field by field from the CLI.

Presets:
- `paper` (default): the paper's models, DINOv2 ViT-B/14, Grounding DINO tiny, SAM ViT-B, by hub id or
  official checkpoint, with segment-anything's automatic-mask defaults, its grid laid over each object's box
  rather than the whole frame (segmentation.py says why). Masks are tracked by SAM 2 (base+) where the paper
  used XMem, like SAM 2 a memory-based video object segmenter.
- `tiny-random`: small randomly initialised models of the same classes, built from configs; for smoke
  tests and plumbing only. Caches made with it are stamped `for_results: false`. It tracks by label
  propagation, which keeps the smoke runs and tests built on it fast; tracker `sam2` tracks with a tiny SAM 2.
- `offline`: for datasets recorded by `hodor sim record`: exact object and part masks from the simulator's
  segmentation rendering, features from MobileNetV2 with ImageNet weights (the one real pretrained backbone
  that installs offline), at 448 px input so that its stride-16 grid puts 8 x 8-pixel cells on a 224 px
  frame: a burner knob (about 100 pixels) then covers one to two cells instead of a fraction of one.
  Frames are re-rendered from the stored simulator states rather than decoded from the dataset's AV1 video:
  the online encoder sees raw renders, and the codec's loss (CRF 20) moved MobileNetV2's scene and object
  features by 11-12 % (relative L2) on the same frame, a train/test gap that belongs to the recording, not to
  the representations the benchmark compares. Up to 6 part slots per object, not 4: the simulator's parts
  of every kitchen object then all fit, the handle a task pulls among them (docs/methods/parts.md says why).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import json
from dataclasses import dataclass, field
from typing import Any

from hodor_schemas import HodorError, to_jsonable

from .model_ids import DINOV2_BASE, GROUNDING_DINO_TINY, MOBILENET_V2, SAM2_BASE_PLUS, TINY, TINY_OWLV2
from .stage_configs import AutoMaskConfig, PartRules, TrackerConfig, precompute_setting


TRACKERS = ("propagate", "sam2")
"""Tracker names (`PrecomputeConfig.tracker`; trackers.py builds them)."""

SLOT_FEATURES = ("pooled", "masked-crop")
"""How object and part slots get their features (`PrecomputeConfig.slot_features`)."""

PRECISIONS = ("float32", "bfloat16")
"""What the image models compute in (`PrecomputeConfig.precision`)."""


@dataclass
class PrecomputeConfig:
    """Everything that decides the content of a cache (and so its fingerprint)."""

    preset: str = precompute_setting("paper", help="""`paper` (the paper's models), `tiny-random` (random tiny models,
        plumbing only) or `offline` (simulator recordings): what every setting not given takes.""")
    masks: str = "sam"
    """`sam`: detector (or boxes, or proposals) + SAM on the first frame, tracked, SAM automatic masks as
    part candidates; `simulator`: masks re-rendered from the simulator state each frame stores."""
    frames: str = precompute_setting("dataset", help="""`dataset`: the dataset's camera frames (decoded video or
        images); `render`: frames re-rendered from the simulator state each frame stores (simulator recordings only),
        which are exactly the frames the online encoder renders during evaluation, where decoded video differs from them
        by the codec's loss.""")
    backbone: str = precompute_setting(DINOV2_BASE, help="""DINOv2 hub id or local directory, `mobilenet_v2-imagenet`,
        or `tiny-random`.""")
    input_size: int | tuple[int, int] = precompute_setting(224, help="""What the backbone sees: one side, the short side
        of each camera's frames, the long side keeping the camera's aspect ratio rounded to the backbone's patch
        multiple (224 gives DINOv2-B/14 a 16 x 16 patch grid on square frames, 16 x 21 at 224 x 294 on 640 x 480 ones);
        or an exact (h, w). Each camera's size is recorded with the cache (`feature_dims`), and the online encoder sees
        frames at it.""")
    detector: str = precompute_setting(GROUNDING_DINO_TINY, help="""Grounding DINO or OWLv2 hub id or local directory,
        `tiny-random` or `tiny-random-owlv2`.""")
    box_threshold: float | None = precompute_setting(None, help="""Minimum detector score for an entity to count as
        found; None: the detector's own, 0.35 for Grounding DINO (its demo's) and 0.1 for OWLv2 (transformers' OWLv2
        example), whose scores run much lower.""")
    sam: str = precompute_setting("vit_b", help="""`vit_b` / `vit_l` / `vit_h` (official checkpoint, looked up in
        $HODOR_MODEL_DIR) or a checkpoint path.""")
    auto_masks: AutoMaskConfig = field(default_factory=AutoMaskConfig)
    parts: PartRules = field(default_factory=PartRules)
    tracker: str = precompute_setting("propagate", help="""How object masks are carried from the first frame through the
        episode: `propagate` (label propagation over the backbone's patch features, no weights of its own) or `sam2`
        (SAM 2's video predictor; the paper preset's).""")
    propagation: TrackerConfig = field(default_factory=TrackerConfig)
    """Label propagation's settings (`tracker = propagate`). Records written before the tracker was a choice hold
    them under `tracker`."""
    sam2_model: str = precompute_setting(SAM2_BASE_PLUS, help="""SAM 2 video checkpoint (`tracker = sam2`): hub id
        (facebook/sam2.1-hiera-tiny, -small, -base-plus, -large) or local directory, or `tiny-random`.""")
    redetect_every: int = precompute_setting(0, help="""Re-run the detector every k frames and replace tracked masks
        with its detections (0: never); SAM 2 takes them as new prompts on their frame.""")
    objects: str | None = precompute_setting(None, help="""None: entities from each episode's task text; `all`: every
        object SAM proposes on the first frame (no task conditioning); otherwise a comma-separated list of entity
        names.""")
    max_objects: int = precompute_setting(8, help="K for `objects = all`.")
    entity_model: str | None = precompute_setting(None, help="""Instruction-tuned LLM (hub id or path) that names
        task-relevant objects; None: built-in rules.""")
    trust_remote_code: bool = precompute_setting(False, flag="--trust-remote-code", help="""Let the entity model's
        checkpoint run its own Python code (transformers' trust_remote_code), for an LLM whose architecture transformers
        does not ship; only for a checkpoint you trust.""")
    boxes_file: str | None = precompute_setting(None, flag="--boxes", help="""JSON file of hand-annotated first-frame
        boxes (see boxes.py) used instead of the detector.""")
    mask_size: int | tuple[int, int] = precompute_setting((112, 112), help="""(h, w) at which masks are stored for
        drawing; one side: a square.""")
    store_dense: bool = precompute_setting(False, flag="--store-dense", help="""Also store the backbone's patch grid
        (the paper's dense-feature baseline).""")
    slot_features: str = precompute_setting("pooled", help="""`pooled` (the paper's, the default): object and part
        features average the whole frame's patch features over each mask; `masked-crop` (not in the paper): each object
        and part is encoded from its own crop with everything outside its mask set to the ImageNet mean, so nothing else
        in the frame reaches its feature.""")
    crop_size: int | tuple[int, int] | None = precompute_setting(None, help="""(h, w) the backbone sees each masked crop
        at (`masked-crop` only), one side for a square; None: `input_size`. A crop holds one object or part, so it needs
        fewer pixels than the whole frame: half the side costs a quarter per slot.""")
    batch_size: int = precompute_setting(8, help="Frames per backbone / SAM encoder call.")
    device: str = "cpu"
    """Where the models run. Not part of a cache's identity: a cache started on one device resumes on another."""
    precision: str = precompute_setting("float32", help="""`float32` or `bfloat16` (autocast): what the backbone and
        SAM's image encoder compute in, on any device. Recorded with the cache, so the online encoder computes the
        features training saw wherever it runs; bfloat16 roughly halves DINOv2's and SAM's time on a recent GPU.""")
    seed: int = precompute_setting(0, help="Seeds tiny-random model weights and any sampling.")
    video_backend: str = "pyav"
    """lerobot decoder; fixed so that a cache does not depend on which decoder a machine happens to have."""

    def __post_init__(self) -> None:
        # One side stands for a square, so that a command line gives these as one number.
        self.mask_size = (self.mask_size, self.mask_size) if isinstance(self.mask_size, int) else self.mask_size
        self.crop_size = (self.crop_size, self.crop_size) if isinstance(self.crop_size, int) else self.crop_size
        if self.masks not in ("sam", "simulator"):
            raise HodorError(f"masks must be 'sam' or 'simulator', not {self.masks!r}")
        if self.frames not in ("dataset", "render"):
            raise HodorError(f"frames must be 'dataset' or 'render', not {self.frames!r}")
        if self.precision not in PRECISIONS:
            raise HodorError(f"`precision` must be one of {', '.join(PRECISIONS)}, not {self.precision!r}")
        if self.tracker not in TRACKERS:
            raise HodorError(f"`tracker` must be one of {', '.join(TRACKERS)}, not {self.tracker!r}")
        if self.slot_features not in SLOT_FEATURES:
            raise HodorError(f"`slot_features` must be one of {', '.join(SLOT_FEATURES)}, not {self.slot_features!r}")
        if self.batch_size < 1:
            raise HodorError("`batch_size` must be at least 1")
        sides = (self.input_size,) if isinstance(self.input_size, int) else self.input_size
        if min(sides) < 1:
            raise HodorError(f"`input_size` {sides[0]} must be positive (pixels the backbone sees)")
        if self.crop_size is not None and min(self.crop_size) < 1:
            raise HodorError(f"`crop_size` {self.crop_size[0]} must be positive (pixels the backbone sees of each crop)")
        if min(self.mask_size) < 1:
            raise HodorError(f"`mask_size` {self.mask_size[0]} must be at least 1 (pixels of the stored masks)")
        if self.max_objects < 1:
            raise HodorError("`max_objects` must be at least 1")
        if self.redetect_every < 0:
            raise HodorError("`redetect_every` must be 0 (never) or a positive number of frames")
        if self.redetect_every and self.objects == "all":
            raise HodorError("`redetect_every` needs named entities: it cannot be used with `objects` all")

    @property
    def for_results(self) -> bool:
        """False when any model that shapes the cache is randomly initialised."""
        used = {self.backbone} | ({self.detector, self.sam} if self.masks == "sam" else set())
        if self.masks == "sam" and self.tracker == "sam2":
            used.add(self.sam2_model)
        return not used & {TINY, TINY_OWLV2}

    @property
    def uses_simulator(self) -> bool:
        """Simulator masks or rendered frames: the dataset must be a `hodor sim record` recording, whose
        per-frame physics states are read."""
        return self.masks == "simulator" or self.frames == "render"

    def to_dict(self) -> dict:
        return to_jsonable(self)

    def identity(self) -> dict:
        """The settings that decide a cache's content (`to_dict` without the device), for its fingerprint."""
        return {k: v for k, v in self.to_dict().items() if k != "device"}

    @classmethod
    def from_dict(cls, values: dict) -> "PrecomputeConfig":
        """Rebuild the config a cache or checkpoint recorded (`to_dict`'s inverse)."""
        nested = {"auto_masks": AutoMaskConfig, "parts": PartRules, "propagation": TrackerConfig}
        tuples = ("input_size", "mask_size", "crop_size")
        if "precision" not in values:
            # Written before precision was a setting: the models then ran in bfloat16 exactly when on CUDA.
            values = {**values, "precision": "bfloat16" if str(values.get("device", "cpu")).startswith("cuda") else "float32"}
        if "auto_masks" in values and "points_per_object" not in values["auto_masks"]:
            # Written before part candidates could be prompted inside the objects: from the whole frame's grid.
            values = {**values, "auto_masks": {**values["auto_masks"], "points_per_object": 0}}
        if isinstance(values.get("tracker"), dict):
            # Written before the tracker was a choice: `tracker` held the settings of label propagation, then the only one.
            values = {**values, "tracker": "propagate", "propagation": values["tracker"]}
        return cls(**{
            k: nested[k](**v) if k in nested else tuple(v) if k in tuples and isinstance(v, list) else v
            for k, v in values.items()
        })


def fingerprint_of(identity: dict) -> str:
    """Hash of everything that decides a cache's content (settings, dataset, episodes, cameras, entities)."""
    return hashlib.sha256(json.dumps(to_jsonable(identity), sort_keys=True).encode()).hexdigest()[:16]


PRESETS: dict[str, dict] = {
    "paper": {"tracker": "sam2"},
    "tiny-random": {
        "backbone": TINY,
        "detector": TINY,
        "sam": TINY,
        # Random SAM weights predict low IoU everywhere; without these filters they still propose masks,
        # so the part machinery runs end to end. Four points per side (of the frame, of each object) keep a smoke run fast.
        "auto_masks": AutoMaskConfig(points_per_side=4, points_per_object=4, pred_iou_thresh=0.0, stability_score_thresh=0.0),
        "box_threshold": 0.0,
        "sam2_model": TINY,
    },
    "offline": {
        "masks": "simulator", "frames": "render", "backbone": MOBILENET_V2, "input_size": (448, 448),
        "parts": PartRules(max_parts=6),
    },
}


def resolve_config(preset: str, overrides: dict) -> PrecomputeConfig:
    """The preset's settings with every non-None override applied (nested settings field by field)."""
    if preset not in PRESETS:
        raise HodorError(f"unknown preset {preset!r}: choose one of {', '.join(PRESETS)}")
    values = {"preset": preset, **PRESETS[preset]}
    for key, value in overrides.items():
        if isinstance(value, dict):
            base = values.get(key) or PrecomputeConfig.__dataclass_fields__[key].default_factory()
            values[key] = dataclasses.replace(base, **{k: v for k, v in value.items() if v is not None})
        elif value is not None:
            values[key] = value
    return PrecomputeConfig(**values)


def preset_values(cls: type, name: str) -> dict[str, Any]:
    """Preset -> the value it gives setting `name` of `cls`: PrecomputeConfig, or one of the stage configs it nests."""
    nested = {AutoMaskConfig: "auto_masks", PartRules: "parts", TrackerConfig: "propagation"}
    configs = {preset: resolve_config(preset, {}) for preset in PRESETS}
    return {preset: getattr(getattr(cfg, nested[cls]) if cls in nested else cfg, name) for preset, cfg in configs.items()}


EXECUTORS = ("local", "ray")
"""What encodes a precompute's episodes (`ExecutorConfig.executor`)."""


@dataclass
class ExecutorConfig:
    """Where a precompute's episodes are encoded. Not part of a cache's identity: a cache started with one executor
    resumes with another, and every executor writes the same cache."""

    executor: str = precompute_setting("local", help="""`local`: one episode after another in this process; `ray`: Ray
        actors, each loading the models once and encoding whole episodes (a worker that dies is restarted and its
        episode encoded again). Ray is the `scale` extra.""")
    address: str | None = precompute_setting(None, help="""Ray cluster to connect to (as ray.init(address=...): auto, or
        ray://HEAD:10001), whose nodes have hodor installed, the dataset at the same path and the cache at the same path
        or URL (its credentials in their environment); default: start Ray on this machine.""")
    workers: int | None = precompute_setting(None, help="""Ray actors, each holding one CPU, at most one per episode
        left to encode. Default: as many as the cluster's CPUs (with `gpus_per_worker`, its GPUs) hold; a Ray started
        here has this machine's CPUs.""")
    gpus_per_worker: float = precompute_setting(0.0, help="""GPUs each Ray actor holds (a fraction shares a GPU); above
        0 its models run on cuda, at 0 on the CPU.""")

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise HodorError(f"`executor` must be one of {', '.join(EXECUTORS)}, not {self.executor!r}")
        if self.executor == "local":
            given = [name for name, unset in (("`address`", self.address is None), ("`workers`", self.workers is None),
                                              ("`gpus_per_worker`", self.gpus_per_worker == 0)) if not unset]
            if given:
                raise HodorError(f"{given[0]} is an option of the Ray executor: add `executor` ray, or leave {given[0]} out")
            return
        if self.workers is not None and self.workers < 1:
            raise HodorError(f"`workers` must be at least 1, not {self.workers}")
        if self.gpus_per_worker < 0:
            raise HodorError(f"`gpus_per_worker` must be 0 or more, not {self.gpus_per_worker}")
        if importlib.util.find_spec("ray") is None:
            raise HodorError("`executor` ray needs Ray, which is not installed: pip install -e '.[scale]'")
