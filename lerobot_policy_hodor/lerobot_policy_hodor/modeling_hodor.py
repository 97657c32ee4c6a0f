"""`HodorPolicy`, LeRobot's face of hodor_train's `SlotTreePolicy`: the one model, held as `self.model`.

Training (`forward`) reads the slot trees of the batch's frames from the cache by dataset index, as `hodor
train` reads them, and the training dataset decodes no video; acting (`select_action`) encodes the raw camera
frames online with the cache's encoder, built when the policy is loaded, and hands the trees to the model. The
model normalises actions and state itself with the cache's statistics, so the processors add none (see
processor_hodor).

Its files are a `hodor train` checkpoint's: model.safetensors holds the model's tensors as hodor_train names them
(no `model.` prefix), and config.json the keys of a hodor one beside LeRobot's (configuration_hodor), so that
`hodor eval` loads a LeRobot checkpoint and LeRobot a `hodor train` one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE
from safetensors.torch import save_file

from hodor_schemas import CacheSpec, EncoderRecord, HodorError, spec_from_cache
from hodor_schemas.storage import find_dataset_cache
from hodor_train import policy as hodor_policy
from hodor_train.batch import Batch, batch_to
from hodor_train.checkpoint import MODEL_NAME, load_weights
from hodor_train.data import open_training_cache
from hodor_train.train import param_groups, policy_for_cache, provenance, set_cache_stats

from .cache_frames import CacheFrames, skip_video_decoding
from .configuration_hodor import HodorConfig
from .observations import ObservationEncoder

NEEDS_CACHE = ("this policy has no cache to build from: train it on a dataset (its cache, made by `hodor precompute --dataset "
               "DATASET`, is found beside it) or name the cache (--policy.cache=CACHE)")


class HodorPolicy(PreTrainedPolicy):
    config_class = HodorConfig
    name = "hodor"

    def __init__(self, config: HodorConfig, dataset_stats: Any = None, dataset_meta: Any = None) -> None:
        """dataset_meta: the training dataset's metadata (LeRobot's make_policy passes it); with it the policy
        trains from `config.cache`. Without it (a saved policy loaded to act) no cache is opened. dataset_stats
        are not used: the model normalises with the cache's statistics."""
        super().__init__(config)
        spec = config.stored_spec()  # None before the policy was first built
        root = None
        if spec is None or dataset_meta is not None:
            if not config.cache and dataset_meta is None:
                raise HodorError(NEEDS_CACHE)
            if not config.cache:
                # The cache `hodor precompute --dataset` wrote beside the dataset by default.
                config.cache = str(find_dataset_cache(Path(dataset_meta.root)))
            root = open_training_cache(config.cache)
        if root is not None:
            # Built to train (a first build, a resumed run, or a checkpoint fine-tuned on another dataset's cache):
            # the inputs, the encoder record, the provenance and the normalisation are the training cache's,
            # recorded as `hodor train` records them. A checkpoint's weights are loaded next (from_pretrained,
            # `_load_as_safetensor`, which then puts this cache's statistics back).
            cache_spec = spec_from_cache(root)
            if spec is not None:
                _check_same_inputs(config, spec, cache_spec)
            meta = provenance(root, config.cache)
            config.cache_spec, config.encoder = meta["cache"]["spec"], meta["encoder"]
            config.for_results, config.not_a_result = meta["for_results"], meta["not_a_result"]
            spec = cache_spec
            self.model = policy_for_cache(config.policy_config(spec), root)
        else:
            # A saved policy loaded to act: the weights and normalisation buffers are loaded next (from_pretrained).
            self.model = hodor_policy.SlotTreePolicy(config.policy_config(spec))
        self._root = root
        config.policy = self.model.config.to_dict()  # what `hodor eval` rebuilds the model from
        self.frames = None
        if dataset_meta is not None:
            # Training: the trees come from the cache, looked up by the frames of LeRobot's batches.
            self.frames = CacheFrames(root, spec, self.model.config, config.train_config(), dataset_meta)
            skip_video_decoding(dataset_meta)
        # Acting (lerobot-eval, lerobot-rollout): the encoder's models load with the policy, not on the first
        # control tick, which would stall by their load time. A policy built to train builds it if it is asked to act.
        self.observations = self._observation_encoder() if dataset_meta is None and self.model.config.cameras else None
        config.input_features = self._input_features(spec)
        config.output_features = {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(spec.action_dim,))}

    def _input_features(self, spec: CacheSpec) -> dict[str, PolicyFeature]:
        """What select_action reads: the cameras the model reads, as LeRobot gives them (3, H, W), and the state."""
        sizes = {cam.key: cam.image_size for cam in spec.cameras}
        features = {cam.key: PolicyFeature(type=FeatureType.VISUAL, shape=(3, *sizes[cam.key])) for cam in self.model.config.cameras}
        if self.model.config.state_dim:
            features[OBS_STATE] = PolicyFeature(type=FeatureType.STATE, shape=(self.model.config.state_dim,))
        return features

    @property
    def device(self) -> torch.device:
        return self.model.cls_token.device

    def _save_pretrained(self, save_directory: Path, state_dict: dict[str, torch.Tensor] | None = None) -> None:
        """config.json and the model's tensors; `state_dict`, LeRobot's gathered one under FSDP, is the wrapper's."""
        self.config._save_pretrained(save_directory)
        tensors = state_dict if state_dict is not None else self.state_dict()
        save_file({k.removeprefix("model."): v.detach().contiguous().cpu() for k, v in tensors.items()},
                  str(Path(save_directory) / MODEL_NAME), metadata={"format": "pt"})

    @classmethod
    def _load_as_safetensor(cls, model: "HodorPolicy", model_file: str, map_location: str, strict: bool) -> "SlotTreePolicy":
        # Always strict: weights that do not fit the config (settings the checkpoint was not trained with) are a
        # one-line HodorError instead of a logged list of missing keys and a half-initialised model.
        load_weights(model.model, Path(model_file))
        if model._root is not None:
            set_cache_stats(model.model, model._root)  # training normalises with its own cache's statistics
        return model

    def get_optim_params(self) -> list[dict[str, Any]]:
        return param_groups(self.model, self.config.weight_decay)

    def reset(self) -> None:
        """Start an episode: forget queued actions; the next observation is encoded as an episode's first frame."""
        self.model.reset()
        if self.observations is not None:
            self.observations.reset()

    def forward(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict]:
        """Behaviour-cloning loss of LeRobot's batch, on the cached trees and action targets of its frames."""
        if self.frames is None:
            raise HodorError("this policy was loaded to act, without a training dataset: train it with lerobot-train and --policy.cache")
        trees = batch_to(self.frames.batch(batch["index"], batch["episode_index"]), self.device)
        loss, _ = self.model(trees)
        return loss, {}

    def _observation(self, batch: dict[str, Any]) -> tuple[dict | None, Any]:
        """(trees, state) of B raw observations, one per environment; each call is their episodes' next frame.
        A policy that reads no camera (the state-only baseline) gets no encoder and no trees."""
        c = self.model.config
        if self.observations is None and c.cameras:
            self.observations = self._observation_encoder()
        trees = self.observations.encode(batch) if c.cameras else None  # fields (B, ...)
        state = batch[OBS_STATE].cpu().numpy() if c.state_dim else None  # (B, S)
        return trees, state

    def _observation_encoder(self) -> ObservationEncoder:
        """The cache's encoder, rebuilt from the checkpoint's record, for the cameras the model reads."""
        c = self.model.config
        record = EncoderRecord.from_dict(self.config.encoder)
        return ObservationEncoder(record, tuple(cam.key for cam in c.cameras), str(self.config.device or "cpu"),
                                  c.object_slots_read(len(record.entities)))

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Any], **kwargs: Any) -> torch.Tensor:
        """The (B, H, A) actions, in the dataset's units, of B raw observations."""
        trees, state = self._observation(batch)
        hodor_batch: Batch = self.model.batch_from_trees(trees, state)
        return self.model.predict_action_chunk(hodor_batch)  # (B, H, A)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Any], **kwargs: Any) -> torch.Tensor:
        """The (B, A) actions, in the dataset's units, of B raw observations (B environments, lerobot-eval's
        `--eval.batch_size`, each with its own action queue): `observation.images.<camera>` (B, 3, H, W) float in
        [0, 1] for each camera the model reads, `observation.state` (B, S), `task` (B texts)."""
        trees, state = self._observation(batch)
        actions = self.model.select_action(trees, state)  # (B, A) numpy, from the environments' action queues
        return torch.from_numpy(actions).to(self.device)  # (B, A)


def _check_same_inputs(config: HodorConfig, spec: CacheSpec, cache_spec: CacheSpec) -> None:
    """A one-line HodorError unless the training cache gives the model the inputs of the checkpoint's cache (the
    same cameras, feature widths, slots, state and action widths), which its weights need; the statistics and
    the frames may differ (fine-tuning on another dataset)."""
    have, want = config.policy_config(cache_spec).to_dict(), config.policy_config(spec).to_dict()
    differ = [name for name in want if have.get(name) != want[name]]
    if differ:
        raise HodorError(
            f"cache {config.cache} gives the policy other inputs than the cache it was trained on ({', '.join(differ)} differ): "
            "fine-tune on a cache precomputed with the checkpoint's preset, cameras and objects (its config.json's `encoder`)"
        )
