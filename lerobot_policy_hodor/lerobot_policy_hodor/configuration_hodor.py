"""`HodorConfig`, what `--policy.type=hodor` takes: the `hodor train` settings, mapped onto hodor_train's
PolicyConfig (inputs and architecture) and TrainConfig (optimiser, schedule, cache reading).

The policy's inputs are fixed by the cache (its cameras, feature widths, entities, action and state widths).
When the policy is first built they are copied from the cache into `cache_spec` and `encoder`, so that a saved
config.json rebuilds the same model, and its online encoder, without the cache.

A saved config.json is also a `hodor train` checkpoint's, and the other way round: `cache`, `encoder` and the
fields after it are the keys of a `hodor train` config.json (hodor_train.policy.save_pretrained, which also writes
LeRobot's `type`), so that `hodor eval` loads a LeRobot checkpoint and LeRobot a `hodor train` one
(--policy.path=RUN/checkpoints/last), whose settings are then read from its PolicyConfig (`settings_of`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig, LRSchedulerConfig
from torch.optim import Optimizer
from torch.optim.lr_scheduler import LambdaLR

from hodor_schemas import CacheSpec, HodorError
from hodor_train.config import NO_LEVELS, PolicyConfig, TrainConfig, parse_levels, policy_config_for_cache
from hodor_train.policy import FORMAT, FORMAT_VERSION
from hodor_train.train import ADAM_BETAS, lr_at

_POLICY = {f.name: f.default for f in dataclasses.fields(PolicyConfig)}
_TRAIN = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
ARCHITECTURE = ("width", "layers", "heads", "dropout", "head", "head_hidden", "horizon", "n_action_steps", "temporal_ensemble",
                "temporal_ensemble_coeff", "normalization", "box_normalization")
"""The PolicyConfig fields a HodorConfig sets as they are (the others come from the cache)."""


@LRSchedulerConfig.register_subclass("hodor_cosine")
@dataclass
class HodorSchedulerConfig(LRSchedulerConfig):
    """`hodor train`'s schedule (hodor_train.train.lr_at): linear warm-up, then cosine decay to lr x min_lr_ratio."""

    num_warmup_steps: int | None = _TRAIN["warmup_steps"]
    """Warm-up steps; -1 means a twentieth of the run's steps."""
    min_lr_ratio: float = _TRAIN["min_lr_ratio"]
    """The decay ends at lr x min_lr_ratio."""

    def build(self, optimizer: Optimizer, num_training_steps: int) -> LambdaLR:
        schedule = TrainConfig(cache="", out="", steps=num_training_steps, warmup_steps=self.num_warmup_steps,
                               min_lr_ratio=self.min_lr_ratio)
        # LambdaLR multiplies the optimizer's lr by the factor, and lr_at is proportional to cfg.lr; LambdaLR
        # counts from 0 for the first optimizer step, lr_at from 1.
        return LambdaLR(optimizer, lambda step: lr_at(step + 1, schedule) / schedule.lr)


@PreTrainedConfig.register_subclass("hodor")
@dataclass
class HodorConfig(PreTrainedConfig):
    cache: dict[str, Any] | str | None = None
    """The slot-tree cache of the training dataset, made by `hodor precompute`, a local path or an fsspec URL (as
    `hodor train --cache`); default: the one cache in the dataset's own folder of caches, DATASET_ROOT/hodor/,
    where precompute writes by default. Training reads its trees and statistics; a trained policy acts without it. (A
    `hodor train` checkpoint records {"path", "spec"} here: read as the path and `cache_spec`. The dict comes
    first in the type: draccus takes the first type a value decodes to, and any value decodes to a str.)"""
    levels: str = "scene,objects,parts"
    """Levels fed to the policy, as `hodor train --levels`: scene, scene,objects, scene,objects,parts, dense or none."""
    cameras: str = ""
    """Comma-separated cameras of the cache to read (full keys or their last part), as `hodor train --cameras`;
    empty: all."""
    objects: str = ""
    """Comma-separated entities of the cache whose slots the policy reads, as `hodor train --objects`; empty: all."""
    use_state: bool = True
    """Feed the proprioceptive state as a token (`hodor train --state/--no-state`)."""

    width: int = _POLICY["width"]
    """Model width (PolicyConfig.width)."""
    layers: int = _POLICY["layers"]
    """Self-attention layers."""
    heads: int = _POLICY["heads"]
    """Attention heads."""
    dropout: float = _POLICY["dropout"]
    """Dropout in the attention encoder."""
    head: str = _POLICY["head"]
    """`concat` (MLP over all output tokens) or `cls` (MLP over the CLS output)."""
    head_hidden: tuple[int, ...] = _POLICY["head_hidden"]
    """Hidden widths of the MLP head; empty: the paper's for `head`."""
    horizon: int = _POLICY["horizon"]
    """H, actions predicted per step (action chunking)."""
    n_action_steps: int = _POLICY["n_action_steps"]
    """Predicted actions executed before predicting again; 0 means all H (1 with temporal ensembling)."""
    temporal_ensemble: bool = _POLICY["temporal_ensemble"]
    """ACT's temporal ensembling: a chunk predicted every step, the live chunks' predictions of a step averaged;
    off: execute each chunk's first n_action_steps actions as they come."""
    temporal_ensemble_coeff: float = _POLICY["temporal_ensemble_coeff"]
    """The ensemble's weights exp(-coeff x i), i = 0 the oldest chunk (ACT's 0.01)."""
    normalization: str = _POLICY["normalization"]
    """`mean_std` or `min_max`, with the cache's statistics."""
    box_normalization: bool = _POLICY["box_normalization"]
    """Normalise the object and part boxes with the training frames' statistics before their projection."""

    lr: float = _TRAIN["lr"]
    """Peak learning rate of AdamW."""
    min_lr_ratio: float = _TRAIN["min_lr_ratio"]
    """The cosine decay ends at lr x min_lr_ratio."""
    warmup_steps: int = _TRAIN["warmup_steps"]
    """Linear warm-up steps; -1 means a twentieth of `--steps`."""
    weight_decay: float = _TRAIN["weight_decay"]
    """AdamW weight decay, on the weights of linear layers only."""
    grad_clip: float = _TRAIN["grad_clip"]
    """Clip the gradient's global norm to this; 0 disables clipping."""
    load: str = _TRAIN["load"]
    """`memory`, `stream` or `auto`: how the cache's slots are read (TrainConfig.load)."""
    read_workers: int = _TRAIN["read_workers"]
    """Processes that read the cache; -1: one per core beyond two, at most 8."""

    cache_spec: dict[str, Any] | None = None
    """The cache's shapes (hodor_schemas.CacheSpec), copied from the cache when the policy is first built."""
    encoder: dict[str, Any] | None = None
    """The cache's EncoderRecord, copied from the cache when the policy is first built: `select_action` rebuilds
    the encoder that made the cache from it."""
    for_results: bool | None = None
    """Whether the policy may be reported (False when the cache is not for results: tiny-random); set with
    `not_a_result`, its reason, from the cache when the policy is first built, as `hodor train` records them."""
    not_a_result: str | None = None
    """Why the policy is not a result (None when it is one)."""
    policy: dict[str, Any] | None = None
    """The model's hodor_train PolicyConfig, set when the policy is built; what `hodor eval` rebuilds the model from.
    In a `hodor train` checkpoint, the inputs and architecture settings above are read from it."""
    format: str = FORMAT
    """config.json's hodor checkpoint format, which `hodor eval` checks."""
    format_version: int = FORMAT_VERSION
    """Its version."""
    train: dict[str, Any] | None = None
    """In a `hodor train` checkpoint only: its training settings (hodor_train.TrainConfig); a LeRobot run's
    optimiser settings are its own (--policy.lr, ...)."""
    step: int | None = None
    """In a `hodor train` checkpoint only: the training step of its weights."""

    normalization_mapping: dict[str, NormalizationMode] = field(default_factory=dict)
    """Empty, so that LeRobot's normaliser steps (which lerobot-train sets up again when it resumes a run or starts
    from --policy.path) leave every feature as it is: the model normalises with the cache's statistics itself."""

    # A hodor policy is trained from its cache: nothing goes to the hub unless asked.
    push_to_hub: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if (self.format, self.format_version) != (FORMAT, FORMAT_VERSION):
            raise HodorError(f"config.json is of format {self.format} {self.format_version}, not {FORMAT} {FORMAT_VERSION}: "
                             "pass a checkpoint written by hodor train or lerobot-train")
        if isinstance(self.cache, dict):
            # A `hodor train` checkpoint: its cache record, and the settings that rebuild its policy on that cache.
            record, self.cache = self.cache, self.cache["path"]
            self.cache_spec = record["spec"]
            for name, value in settings_of(PolicyConfig.from_dict(self.policy), CacheSpec.from_dict(self.cache_spec)).items():
                setattr(self, name, value)
        # Settings that need no cache are checked now, before lerobot opens the dataset.
        parse_levels(self.levels)
        self.train_config()
        if self.normalization_mapping:
            raise HodorError("--policy.normalization_mapping must stay empty: the policy normalises with the cache's "
                             "statistics; choose how with --policy.normalization=mean_std|min_max")

    def policy_config(self, spec: CacheSpec) -> PolicyConfig:
        """The hodor_train PolicyConfig these settings give on a cache of shapes `spec`."""
        return policy_config_for_cache(
            spec, levels=self.levels, cameras=_names(self.cameras), use_state=self.use_state, objects=_names(self.objects),
            **{name: getattr(self, name) for name in ARCHITECTURE},
        )

    def train_config(self) -> TrainConfig:
        """The TrainConfig of the optimiser and the cache reading (LeRobot picks the frames: no validation split)."""
        return TrainConfig(
            cache=self.cache or "", out="", lr=self.lr, min_lr_ratio=self.min_lr_ratio, warmup_steps=self.warmup_steps,
            weight_decay=self.weight_decay, grad_clip=self.grad_clip, load=self.load, read_workers=self.read_workers,
            val_fraction=0.0,
        )

    def stored_spec(self) -> CacheSpec | None:
        """`cache_spec` as a CacheSpec; None before the policy was first built."""
        return None if self.cache_spec is None else CacheSpec.from_dict(self.cache_spec)

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.lr, betas=ADAM_BETAS, weight_decay=self.weight_decay, grad_clip_norm=self.grad_clip)

    def get_scheduler_preset(self) -> HodorSchedulerConfig:
        return HodorSchedulerConfig(num_warmup_steps=self.warmup_steps, min_lr_ratio=self.min_lr_ratio)

    def validate_features(self) -> None:
        """Nothing to check against LeRobot's features: the policy's inputs are the cache's (see `cache_spec`)."""

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        # The H target actions of a frame come from the cache (hodor_train.data.action_targets), as in `hodor train`.
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None


def _names(text: str) -> tuple[str, ...]:
    return tuple(name.strip() for name in text.split(",") if name.strip())


def settings_of(policy: PolicyConfig, spec: CacheSpec) -> dict[str, Any]:
    """The HodorConfig settings that resolve to `policy` on a cache of shapes `spec` (the inverse of
    HodorConfig.policy_config). A HodorError for a policy whose cameras read different levels (`hodor train
    --camera-levels`), which one --policy.levels cannot say."""
    if policy.privileged_dim:
        raise HodorError("this checkpoint is an oracle (hodor train --privileged): it reads the simulator's privileged state, "
                         "which LeRobot's observations do not carry; evaluate it with `hodor eval`")
    levels = {cam.levels for cam in policy.cameras}
    if len(levels) > 1:
        raise HodorError("this checkpoint's cameras read different levels (hodor train --camera-levels), which LeRobot's "
                         "--policy.levels cannot express: evaluate it with `hodor eval`")
    return {
        "levels": ",".join(levels.pop()) if levels else NO_LEVELS,
        "cameras": ",".join(cam.key for cam in policy.cameras),
        "objects": ",".join(spec.entities[k] for k in policy.object_slots),
        "use_state": policy.state_dim > 0,
        **{name: getattr(policy, name) for name in ARCHITECTURE},
    }
