"""The slot trees of a LeRobot dataset's frames, read from the dataset's cache by the frames' dataset index.

LeRobot picks the training frames; each batch carries their absolute dataset `index` (and `episode_index`;
`frame_index` does not survive LeRobot's pre-processor). A frame at index i of episode e is row
start(e) + (i - dataset_from_index(e)) of the cache, whose episodes lie back to back. The batches themselves
are hodor_train's (`CacheData.frames_batch`): the same slots, dtypes and H-step action targets as `hodor train`.
Since no pixel is read in training, the training dataset stops decoding its camera videos (`skip_video_decoding`).
"""

from __future__ import annotations

import numpy as np
import torch
import zarr

from hodor_schemas import CacheSpec, HodorError
from hodor_train.batch import Batch
from hodor_train.config import PolicyConfig, TrainConfig
from hodor_train.data import CacheData

FIX = "pass the cache made from this dataset (`hodor precompute --dataset DATASET_ROOT --out CACHE`)"


class CacheFrames:
    """Batches of dataset frames from the cache, in hodor_train's batch layout (hodor_train.batch)."""

    def __init__(self, root: zarr.Group, spec: CacheSpec, policy: PolicyConfig, train: TrainConfig, dataset_meta) -> None:
        """dataset_meta: the LeRobotDatasetMetadata of the training dataset, which must be the cache's."""
        self.cache = train.cache
        check_dataset(spec, dataset_meta, self.cache)
        firsts = np.asarray(dataset_meta.episodes["dataset_from_index"])  # (E,) dataset index of each episode's first frame
        starts = root["episodes/start"][:]  # (cache episodes,) its first row
        # (N,) cache row of every dataset frame; -1 for frames of episodes the cache does not hold.
        self.rows = np.full(int(dataset_meta.total_frames), -1, np.int64)
        for pos, (episode, length) in enumerate(zip(spec.episodes, spec.lengths)):
            self.rows[firsts[episode]:firsts[episode] + length] = starts[pos] + np.arange(length)
        self.data = CacheData(root, policy, train)

    def batch(self, index: torch.Tensor, episode_index: torch.Tensor) -> Batch:
        """The batch of the frames at dataset `index` (B,) of episodes `episode_index` (B,), on the CPU."""
        rows = self.rows[index.cpu().numpy()]  # (B,)
        if (rows < 0).any():
            missing = sorted(set(episode_index.cpu().numpy()[rows < 0].tolist()))
            raise HodorError(
                f"episode {missing[0]} is not in the cache {self.cache}: train on the cache's episodes "
                f"(--dataset.episodes) or precompute that episode"
            )
        return self.data.frames_batch(rows)


def check_dataset(spec: CacheSpec, dataset_meta, cache: str) -> None:
    """Raise a one-line HodorError unless every episode of the cache has its length in the dataset and the
    action and state widths agree: a cache of another dataset would pair its frames with the wrong trees."""
    lengths = np.asarray(dataset_meta.episodes["length"])  # (E,) frames of each dataset episode
    for episode, length in zip(spec.episodes, spec.lengths):
        if episode >= len(lengths) or lengths[episode] != length:
            held = f"{lengths[episode]} in the dataset" if episode < len(lengths) else "the dataset has no such episode"
            raise HodorError(f"cache {cache} is not of this dataset: its episode {episode} has {length} frames, {held}; {FIX}")
    features = dataset_meta.features
    widths = {"action": spec.action_dim, "observation.state": spec.state_dim}
    for key, width in widths.items():
        have = int(np.prod(features[key]["shape"])) if key in features else 0
        if have != width:
            raise HodorError(f"cache {cache} is not of this dataset: its {key} is {width}-d, the dataset's {have}-d; {FIX}")


def skip_video_decoding(dataset_meta) -> None:
    """Drop the video features from the training dataset's metadata, so that LeRobot's dataset stops decoding them.

    LeRobot 0.6's dataset reader decodes every video feature of its metadata for every item it returns, whatever
    the policy's input features say (DatasetReader.get_item), and decoding is most of a training step's data cost
    here. lerobot-train hands the policy the training dataset's own metadata object, which its reader reads on
    every item and which its DataLoader workers receive with the dataset, so removing the videos from it is what
    stops the decoding. Cameras stored as images are columns of the dataset's table and are still read."""
    for key in dataset_meta.video_keys:
        del dataset_meta.features[key]
