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
from hodor_schemas.errors import name_settings
from hodor_schemas.settings import POLICY, default_of, settings
from hodor_train.config import NO_LEVELS, InputsConfig, PolicyConfig, TrainConfig, parse_levels, policy_config_for_cache
from hodor_train.policy import FORMAT, FORMAT_VERSION
from hodor_train.train import ADAM_BETAS, lr_at

from .errors import lerobot_flags

SETTINGS = {cls: tuple(f.name for f, _, s in settings(cls) if s.lerobot == POLICY) for cls in (InputsConfig, PolicyConfig, TrainConfig)}
"""The settings of hodor train's configs that `--policy.NAME` takes (`hodor_schemas.settings`), per config."""
_TRAIN = {f.name: f.default for f in dataclasses.fields(TrainConfig)}


def with_settings(cls: type) -> type:
    """Add to the class, before it becomes a dataclass, one field per setting of `SETTINGS`, with the setting's type,
    default and help. draccus reads a field's help from its source docstring, which a made field has none of: it
    takes `custom_args`, argparse's own keywords, instead (argparse formats help with %, so a % is doubled)."""
    for config in SETTINGS:
        for field, kind, setting in settings(config):
            if setting.lerobot == POLICY:
                cls.__annotations__[field.name] = kind
                setattr(cls, field.name, dataclasses.field(
                    default=default_of(field), metadata={"custom_args": {"help": setting.help.replace("%", "%%")}}))
    return cls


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
@with_settings
class HodorConfig(PreTrainedConfig):
    """`--policy.type=hodor`: the fields below, then (made by `with_settings`) hodor train's settings of the policy's
    inputs (`levels`, `cameras`, ...), architecture (`width`, `horizon`, ...), optimiser and schedule (`lr`,
    `warmup_steps`, ...) and cache reading (`load`, `read_workers`)."""

    cache: dict[str, Any] | str | None = None
    """The slot-tree cache of the training dataset, made by `hodor precompute`, a local path or an fsspec URL (as
    `hodor train --cache`); default: the one cache in the dataset's own folder of caches, DATASET_ROOT/hodor/,
    where precompute writes by default. Training reads its trees and statistics; a trained policy acts without it. (A
    `hodor train` checkpoint records {"path", "spec"} here: read as the path and `cache_spec`. The dict comes
    first in the type: draccus takes the first type a value decodes to, and any value decodes to a str.)"""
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
        # Settings that need no cache are checked now, before lerobot opens the dataset. draccus reports an error of
        # a config's own checks inside its message of the value it could not decode, past the error hook
        # (errors.py), so the settings the error names are written as LeRobot's options here.
        try:
            parse_levels(self.levels)
            self.train_config()
        except HodorError as error:
            raise HodorError(name_settings(str(error), lerobot_flags("policy", type(self)))) from None
        if self.normalization_mapping:
            raise HodorError("--policy.normalization_mapping must stay empty: the policy normalises with the cache's "
                             "statistics; choose how with --policy.normalization=mean_std|min_max")

    def policy_config(self, spec: CacheSpec) -> PolicyConfig:
        """The hodor_train PolicyConfig these settings give on a cache of shapes `spec`."""
        return policy_config_for_cache(spec, InputsConfig(**self._values(InputsConfig)), **self._values(PolicyConfig))

    def train_config(self) -> TrainConfig:
        """The TrainConfig of the optimiser and the cache reading (LeRobot picks the frames: no validation split)."""
        return TrainConfig(cache=self.cache or "", out="", val_fraction=0.0, **self._values(TrainConfig))

    def _values(self, config: type) -> dict[str, Any]:
        return {name: getattr(self, name) for name in SETTINGS[config]}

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
        **{name: getattr(policy, name) for name in SETTINGS[PolicyConfig]},
    }
