"""Configs of `hodor train`: what the policy reads of a cache, the policy (what rebuilds the model), and training.

They validate themselves in `__post_init__`, raising `HodorError` with a one-line message; PolicyConfig and
TrainConfig round-trip through JSON (`to_dict` / `from_dict`), which is how runs and checkpoints store them. Their
user settings are declared with `hodor_schemas.settings.setting`, from which `hodor train`'s options and the
LeRobot plugin's `--policy.*` fields are made.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from hodor_schemas import CacheSpec, HodorError
from hodor_schemas.settings import setting
from hodor_schemas.slots import LEVELS

# LEVELS, the slot-tree levels a camera can feed the policy, and the `SlotTree` fields each of them reads
# (slots.LEVEL_FIELDS) come from the slot table. `dense` is the patch grid (the paper's dense baseline).
HEAD_HIDDEN = {"concat": (512, 256, 128), "cls": (1024, 1024)}
"""The paper's MLP head widths: concat of all tokens in simulation, CLS token on the real robot."""


NO_LEVELS = "none"
"""The levels text of a camera the policy does not read: `--levels none` leaves only the state token (the
state-only baseline, which brackets the representations from below)."""


def parse_levels(text: str) -> tuple[str, ...]:
    """'scene,objects' -> ('scene', 'objects'), in the canonical order of LEVELS; 'none' -> ()."""
    if text.strip() == NO_LEVELS:
        return ()
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in LEVELS]
    if unknown or not names:
        raise HodorError(f"unknown levels {text!r}: use a comma-separated subset of {','.join(LEVELS)}, or {NO_LEVELS}")
    return tuple(level for level in LEVELS if level in names)


@dataclass(frozen=True)
class CameraInput:
    """One camera as the policy reads it."""

    key: str
    """Dataset camera key, as in the cache and in the trees given to `select_action`."""
    levels: tuple[str, ...]
    """Levels of this camera that become tokens (subset of LEVELS)."""
    scene_dim: int
    """Ds, width of the scene feature."""
    slot_dim: int
    """D, width of object, part and dense features."""
    dense_grid: tuple[int, int] | None = None
    """(gh, gw) of the patch grid; needed when `dense` is among the levels."""

    def __post_init__(self) -> None:
        if not self.levels or any(level not in LEVELS for level in self.levels):
            raise HodorError(f"camera {self.key}: levels {self.levels} must be a non-empty subset of {LEVELS}")
        if "dense" in self.levels and self.dense_grid is None:
            raise HodorError(f"camera {self.key}: the cache stores no dense patch grid; re-run hodor precompute with `store_dense`")


@dataclass(frozen=True)
class PolicyConfig:
    """Everything that rebuilds a `SlotTreePolicy`: its inputs (fixed by the cache) and its architecture."""

    cameras: tuple[CameraInput, ...]
    """The cameras read; none for a state-only policy (CLS and state tokens only)."""
    num_objects: int
    """K, object slots per camera (the cache's entities)."""
    action_dim: int
    state_dim: int
    """Width of the proprioceptive state token; 0 means no state token."""
    privileged_dim: int = 0
    """Width of the privileged-state token: what a simulator knows and a camera must find out (the kitchen's
    furniture offset and its target relative to the hand, `frames/privileged` of the cache). A policy handed it
    is the oracle that brackets the representations from above; 0 means no such token."""
    width: int = setting(256, help="Model width: every token is projected to it.")
    layers: int = setting(1, help="Self-attention layers (the paper uses one).")
    heads: int = setting(8, help="Attention heads.")
    dropout: float = setting(0.0, help="""Dropout in the attention encoder (not in the head).""")
    # 0: in the kitchen's regime 0.1 cost the oracle 0.15-0.4 of success (docs/results.md, the regime).
    head: str = setting("concat", help="""`concat`: MLP over all output tokens (paper, simulation); `cls`: MLP over the CLS
        output (paper, real robot).""")
    head_hidden: tuple[int, ...] = setting((), flag="--hidden", help="""Hidden widths of the MLP head, for example 512,256,128
        (concat's) or 1024,1024 (cls's); empty: the paper's widths for `head`.""")
    horizon: int = setting(8, help="H, actions predicted per step (action chunking).")
    # Departure from the paper's single-step policy (1): chunks of 8 executed with the temporal ensemble are what
    # let the kitchen's oracle reach its experts (docs/results.md, the regime).
    n_action_steps: int = setting(0, help="""Predicted actions executed before predicting again; 0 means all H (1 with
        temporal ensembling).""")
    temporal_ensemble: bool = setting(True, help="""ACT's temporal ensembling at execution: a chunk is predicted at every step
        and the executed action is the mean of every live chunk's prediction for that step (weights:
        temporal_ensemble_coeff); off executes each chunk's first n_action_steps actions as they come.""")
    temporal_ensemble_coeff: float = setting(0.01, help="""The ensemble's weights exp(-coeff x i), i = 0 the oldest chunk
        (ACT's 0.01; 0 averages them equally).""")
    normalization: str = setting("mean_std", help="""How actions and state are normalised with the cache's statistics:
        `mean_std` or `min_max` (to [-1, 1]).""")
    box_normalization: bool = setting(True, help="""Normalise the object and part boxes with the training frames'
        statistics (per camera and level, mean and std) before their projection.""")
    # Departure from the paper, which projects the raw [0, 1] box: a few cm of furniture offset move a box by a
    # few hundredths, which a raw box hands the policy as a tiny change of a large input.
    object_slots: tuple[int, ...] = ()
    """Indices of the cache's object slots the policy reads (with their part slots); empty: all of them.
    A policy trained on a cache of every object can so read only the task's object, from the same cache."""
    parts_per_object: int = 0
    """M of the cache, locating the part slots of each object slot; needed with `object_slots`."""

    def __post_init__(self) -> None:
        if not self.head_hidden:
            object.__setattr__(self, "head_hidden", HEAD_HIDDEN.get(self.head, ()))
        if not self.n_action_steps:
            object.__setattr__(self, "n_action_steps", 1 if self.temporal_ensemble else self.horizon)
        if not self.cameras and not self.state_dim and not self.privileged_dim:
            raise HodorError("the policy reads nothing: give it a camera's levels or the state")
        if self.head not in HEAD_HIDDEN:
            raise HodorError(f"unknown head {self.head!r}: use concat or cls")
        if self.width < 1 or self.heads < 1 or self.width % self.heads:
            raise HodorError(f"width {self.width} must be a positive multiple of heads {self.heads}")
        if self.layers < 1:
            raise HodorError("layers must be at least 1")
        if not 0 <= self.dropout < 1:
            raise HodorError(f"dropout {self.dropout} must be in [0, 1)")
        if any(h < 1 for h in self.head_hidden):
            raise HodorError(f"head hidden widths {self.head_hidden} must be positive")
        if self.horizon < 1 or not 1 <= self.n_action_steps <= self.horizon:
            raise HodorError(f"need horizon >= 1 and 1 <= n-action-steps <= horizon (got {self.horizon}, {self.n_action_steps})")
        if self.temporal_ensemble and self.n_action_steps != 1:
            raise HodorError(f"temporal ensembling predicts a chunk every step: n-action-steps must be 1 (got {self.n_action_steps}); "
                             "turn the ensemble off to execute several actions of each chunk")
        if self.normalization not in ("mean_std", "min_max"):
            raise HodorError(f"unknown normalization {self.normalization!r}: use mean_std or min_max")
        if self.num_objects < 0 or self.action_dim < 1 or self.state_dim < 0 or self.privileged_dim < 0:
            raise HodorError("num_objects >= 0, action_dim >= 1, state_dim >= 0 and privileged_dim >= 0 are required")
        if self.object_slots and (len(self.object_slots) != self.num_objects or self.parts_per_object < 0):
            raise HodorError("object_slots must list num_objects slot indices, with parts_per_object set")

    def object_slots_read(self, cache_objects: int) -> tuple[bool, ...]:
        """Per object slot of the cache (`cache_objects` of them): whether some camera reads its object or
        part features. The online encoder computes the features of these slots only."""
        if not any({"objects", "parts"} & set(cam.levels) for cam in self.cameras):
            return (False,) * cache_objects
        slots = set(self.object_slots or range(cache_objects))
        return tuple(k in slots for k in range(cache_objects))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PolicyConfig":
        cameras = tuple(
            CameraInput(**{**c, "levels": tuple(c["levels"]), "dense_grid": tuple(c["dense_grid"]) if c.get("dense_grid") else None})
            for c in d["cameras"]
        )
        # A config written before temporal ensembling existed executed its chunks as they came.
        # One written before box normalisation existed projected the raw boxes.
        return cls(**{"temporal_ensemble": False, "box_normalization": False, **d, "cameras": cameras, "head_hidden": tuple(d.get("head_hidden", ())),
                      "object_slots": tuple(d.get("object_slots", ()))})


@dataclass(frozen=True)
class InputsConfig:
    """What the policy reads of a cache, by name; `policy_config_for_cache` resolves it against the cache's shapes."""

    levels: str = setting("scene,objects,parts", help="""Levels fed to the policy: scene (the DINOv2-CLS baseline),
        scene,objects (no parts), scene,objects,parts, dense (the patch grid, when the cache stores it), or none (no
        camera: the state-only baseline, for a cache with state).""")
    camera_levels: tuple[str, ...] = setting((), lerobot=None, help="""CAMERA=LEVELS for one camera, for example
        wrist=scene (wrist=none leaves it out); the other cameras read `levels`.""")
    # Not on LeRobot's surface: a policy of one level set per camera is what its config.json can say back
    # (lerobot_policy_hodor.configuration_hodor.settings_of).
    cameras: str = setting("", help="""Comma-separated cameras of the cache to read (full keys or their last part);
        empty: all.""")
    objects: str = setting("", help="""Comma-separated entities of the cache whose object and part slots the policy reads,
        for example the task's object from a cache of every object; empty: all.""")
    use_state: bool = setting(True, flag="--state/--no-state", help="""Feed the proprioceptive state as a token, when the
        cache has one.""")
    use_privileged: bool = setting(False, flag="--privileged/--no-privileged", lerobot=None, help="""Also feed the
        cache's privileged state (a kitchen recording's furniture offset and the target relative to the hand) as a
        token: the oracle, the bracket above every representation; `hodor eval` hands it the kitchen's.""")
    # Not on LeRobot's surface: LeRobot's observations carry no privileged state.


def policy_config_for_cache(spec: CacheSpec, inputs: InputsConfig = InputsConfig(), **architecture: Any) -> PolicyConfig:
    """Resolve the user's choice of inputs against a cache.

    `inputs.levels` applies to every camera not named in `inputs.camera_levels`; `inputs.cameras` keeps only
    those cameras (all when empty). A camera may be named by its full key or by its last dot-separated part
    (`wrist` for `observation.images.wrist`). Levels `none` leave a camera out; with every camera left out the
    policy reads only the state (the state-only baseline). `inputs.objects` keeps only those entities' slots (all
    when empty). `inputs.use_privileged` adds the cache's privileged state (the oracle). `architecture` holds the
    remaining PolicyConfig fields.
    """
    objects, cameras = _names(inputs.objects), _names(inputs.cameras)
    camera_levels = _camera_levels(inputs.camera_levels)
    use_state, use_privileged = inputs.use_state, inputs.use_privileged
    unknown = [name for name in objects if name not in spec.entities]
    if unknown:
        raise HodorError(f"object {unknown[0]!r} is not in the cache: its entities are {', '.join(spec.entities)}")
    slots = tuple(spec.entities.index(name) for name in objects)
    keys = [c.key for c in spec.cameras]
    chosen = [_camera_key(name, keys) for name in cameras] if cameras else keys
    overrides = {_camera_key(name, keys): parse_levels(value) for name, value in camera_levels.items()}
    dropped = [key for key in overrides if key not in chosen]
    if dropped:
        raise HodorError(f"`camera_levels` names {dropped[0]}, which `cameras` leaves out")
    default = parse_levels(inputs.levels)
    read = tuple(
        CameraInput(key=c.key, levels=overrides.get(c.key, default), scene_dim=c.scene_dim, slot_dim=c.slot_dim, dense_grid=c.dense_grid)
        for c in spec.cameras if c.key in chosen and overrides.get(c.key, default)
    )
    if not read and not spec.state_dim:
        raise HodorError("levels none leave the policy only the state, but the cache has none (its dataset has no observation.state)")
    if use_privileged and not spec.privileged_dim:
        raise HodorError("the cache holds no privileged state: record the dataset again with `hodor sim record` (it stores "
                         "the privileged state as sim.privileged) and precompute it again, or train without `use_privileged`")
    if not read and not use_state and not use_privileged:
        raise HodorError("`levels` none without `use_state` leave the policy nothing to read")
    return PolicyConfig(
        cameras=read, num_objects=len(slots) if slots else spec.num_objects, action_dim=spec.action_dim,
        state_dim=spec.state_dim if use_state else 0, privileged_dim=spec.privileged_dim if use_privileged else 0, object_slots=slots,
        parts_per_object=spec.max_parts if slots else 0, **architecture,
    )


def _names(text: str) -> tuple[str, ...]:
    return tuple(name.strip() for name in text.split(",") if name.strip())


def _camera_levels(items: tuple[str, ...]) -> dict[str, str]:
    pairs = {}
    for item in items:
        camera, sep, levels = item.partition("=")
        if not sep or not camera or not levels:
            raise HodorError(f"`camera_levels` {item!r}: expected CAMERA=LEVELS, for example wrist=scene")
        pairs[camera] = levels
    return pairs


def _camera_key(name: str, keys: list[str]) -> str:
    matches = [k for k in keys if name in (k, k.rsplit(".", 1)[-1])]
    if len(matches) != 1:
        raise HodorError(f"camera {name!r} is {'ambiguous' if matches else 'not in the cache'}: the cache has {', '.join(keys)}")
    return matches[0]


@dataclass
class TrainConfig:
    """How a policy is trained: data, optimisation, logging. Stored resolved in the run's config.json."""

    cache: str = setting(lerobot="--policy.cache", help="""The Zarr slot-tree cache made by `hodor precompute`: a local
        path or an fsspec URL (s3://bucket/prefix/cache.zarr, gs://..., with credentials and endpoint from the
        environment). A resumed run defaults to its own.""")
    # LeRobot's --policy.cache is the plugin's own field: it also takes the record a checkpoint keeps, and is found
    # beside the dataset when not given.
    out: str = setting(lerobot="--output_dir", help="""Run folder, on local disk (a local path, not a URL): holds
        metrics.jsonl, tb/, config.json and checkpoints/{last,step-N}/.""")
    steps: int = setting(10_000, lerobot="--steps", help="""Total optimisation steps. A resumed run may be given more:
        the cosine decay is stretched to the new total (the rate goes up to the longer schedule's value at the current
        step) and warm-up is not repeated.""")
    batch_size: int = setting(64, lerobot="--batch_size", help="""Frames per step; under torchrun the global batch, of
        which every process takes an equal slice.""")
    lr: float = setting(1e-3, help="Peak learning rate of AdamW.")
    # The kitchen's regime was measured with 1e-3 on every task (at dropout 0 the microwave's oracle did as well
    # with 3e-4; docs/results.md, the regime).
    min_lr_ratio: float = setting(0.1, help="The cosine decay ends at lr x min_lr_ratio.")
    warmup_steps: int = setting(-1, help="""Linear warm-up steps; -1 means a twentieth of `steps` (resolved when the run
        starts and kept when it resumes).""")
    weight_decay: float = setting(0.01, help="""AdamW weight decay, applied to the weights of linear layers only (not
        biases, norms, embeddings).""")
    grad_clip: float = setting(1.0, help="Clip the gradient's global norm to this; 0 disables clipping.")
    seed: int = setting(0, lerobot="--seed", help="Seeds Python, NumPy and torch, the train/validation split and the data order.")
    val_fraction: float = setting(0.1, lerobot=None, help="""Fraction of episodes held out for validation (at least one
        when the cache has two or more).""")
    # LeRobot's training has no validation split: it trains on every frame its dataset gives.
    episodes: tuple[int, ...] = setting((), lerobot="--dataset.episodes", help="""Dataset episode indices to use (train and
        validation), for example 0-4 or 0,2,5-7, whose frames the normalisation statistics also come from: learning
        curves over the number of demonstrations from one cache; empty: every episode of the cache, and the cache's
        statistics.""")
    val_frames: int = setting(4096, lerobot=None, help="Validation frames used at most (evenly spaced over the held-out episodes).")
    log_every: int = setting(10, lerobot="--log_freq", help="""Steps between rows of metrics.jsonl (their `loss` is the mean
        training loss since the previous row).""")
    val_every: int = setting(500, lerobot=None, help="Steps between validations; the last step is always validated.")
    save_every: int = setting(1000, lerobot="--save_freq", help="Steps between `checkpoints/step-N/`; the last step is always saved.")
    resume_every: int = setting(0, lerobot=None, help="""Steps between updates of `checkpoints/last/` alone (what `--resume`
        continues from) between the kept checkpoints, so that a run killed without warning (a machine taken back) loses
        at most these steps; 0: only at `save_every`. Ctrl-C always saves.""")
    device: str = setting("auto", lerobot="--policy.device", help="""`auto` (CUDA when available), `cpu`, `cuda` or `cuda:N`;
        under torchrun CUDA is cuda:LOCAL_RANK.""")
    amp: bool = setting(True, lerobot="--policy.use_amp", help="Mixed precision (bfloat16 autocast) on CUDA; ignored on the CPU.")
    load: str = setting("auto", help="""`memory`: read the cache into memory; `stream`: read it by blocks while training;
        `auto`: memory when it fits.""")
    block_frames: int = 256
    """Consecutive frames read together when streaming; also the unit of the shuffle (see data.BatchOrder)."""
    shuffle_blocks: int = 64
    """Blocks whose frames are shuffled together: the shuffle buffer is block_frames x shuffle_blocks frames."""
    read_workers: int = setting(-1, help="""Processes that read the cache (into memory, or while streaming); 0 reads in
        this process; -1 means one per core beyond two, at most 8.""")
    ema: bool = setting(True, lerobot=None, help="""Checkpoints hold, and validation scores, an exponential moving average
        of the weights, updated after every step as in diffusion policies: steadier in evaluation than the last step's
        raw weights, which training continues from; off, checkpoints hold the raw weights.""")
    # Not on LeRobot's surface: lerobot-train saves the weights it optimises.
    ema_power: float = 0.75
    """How fast the EMA's decay grows with the step: decay = min(ema_max_decay, 1 - step ** -ema_power)."""
    ema_max_decay: float = 0.9999
    """The EMA's decay at most: it then averages over about 1 / (1 - ema_max_decay) steps."""

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "log_every", "val_every", "save_every", "val_frames", "block_frames", "shuffle_blocks"):
            if getattr(self, name) < 1:
                raise HodorError(f"`{name}` must be at least 1 (got {getattr(self, name)})")
        if self.lr <= 0 or not 0 <= self.min_lr_ratio <= 1:
            raise HodorError("`lr` must be positive and `min_lr_ratio` in [0, 1]")
        if self.resume_every < 0:
            raise HodorError(f"`resume_every` must be 0 (only at `save_every`) or more (got {self.resume_every})")
        if self.read_workers < -1:
            raise HodorError("`read_workers` must be -1 (automatic), 0 or more")
        if self.warmup_steps < -1 or self.weight_decay < 0 or self.grad_clip < 0:
            raise HodorError("`warmup_steps`, `weight_decay` and `grad_clip` must be non-negative")
        if not 0 <= self.val_fraction < 1:
            raise HodorError(f"`val_fraction` {self.val_fraction} must be in [0, 1)")
        if self.ema_power <= 0 or not 0 <= self.ema_max_decay < 1:
            raise HodorError(f"`ema_power` must be positive and `ema_max_decay` in [0, 1) (got {self.ema_power} and {self.ema_max_decay})")
        if self.load not in ("auto", "memory", "stream"):
            raise HodorError(f"unknown `load` mode {self.load!r}: use auto, memory or stream")
        if self.warmup_steps == -1:
            self.warmup_steps = self.steps // 20
        self.episodes = tuple(sorted(set(self.episodes)))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TrainConfig":
        return cls(**{**d, "episodes": tuple(d.get("episodes", ()))})
