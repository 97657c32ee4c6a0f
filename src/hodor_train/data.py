"""Training data from a slot-tree cache: episode split, normalisation statistics, action targets, frame order
and batches.

The per-camera arrays the policy reads are held in memory (features stay float16, as stored) when they fit
in half the available memory, else they are streamed: read a few thousand frames at a time, in contiguous
blocks, by a background thread one shuffle window ahead of training; both reads can use worker processes
(cache_io.RowReader). Frame-level arrays (actions, state) are always in memory. Batches are assembled by
another background thread, so neither reading nor gathering runs on the training step's critical path.

Which frames make up the batch of step s is a pure function of (seed, s) (see BatchOrder), the same in both
modes: a resumed run sees exactly the batches an uninterrupted one would. Under torchrun every process takes
its slice of each of these batches (rank_rows), so the global batch of a step does not depend on the number
of processes.

The background threads use NumPy only: a torch op there would start a second OpenMP pool whose spinning
threads take the cores from the training step (measured: 2.5x slower steps on two cores).
"""

from __future__ import annotations

import os
import queue
import threading
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np
import torch
import zarr

from hodor_schemas import CacheError, open_cache
from hodor_schemas.cache_layout import frame_stats
from hodor_schemas.slots import LEVEL_FIELDS, field_path

from .batch import Batch
from .cache_io import RowReader, contiguous_runs, default_workers
from .config import PolicyConfig, TrainConfig
from .distributed import Ranks


def open_training_cache(path: str | Path) -> zarr.Group:
    """Open a cache for training: valid schema, complete, with actions."""
    root = open_cache(path)
    if "frames/action" not in root or root["frames/action"].ndim != 2 or root["frames/action"].shape[1] == 0:
        raise CacheError(f"cache {path} has no actions: hodor train needs a dataset with an `action` feature")
    return root


def split_episodes(n_episodes: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded episode-level split: (train positions, validation positions), each sorted.

    At least one validation episode when val_fraction > 0 and there are two or more episodes; always at least
    one training episode.
    """
    n_val = max(int(round(n_episodes * val_fraction)), 1 if val_fraction > 0 else 0)
    n_val = min(n_val, n_episodes - 1)
    perm = np.random.default_rng([seed, 0xE915]).permutation(n_episodes)
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def episode_positions(index: np.ndarray, episodes: tuple[int, ...]) -> np.ndarray:
    """Positions in the cache (its episodes/index order) of the dataset episodes `episodes`; all when empty."""
    if not episodes:
        return np.arange(len(index))
    missing = sorted(set(episodes) - set(index.tolist()))
    if missing:
        raise CacheError(f"episodes {missing} are not in the cache (it holds episodes {index.min()}-{index.max()})")
    return np.flatnonzero(np.isin(index, episodes))


def normalization_stats(root: zarr.Group, episodes: tuple[int, ...]) -> dict[str, dict[str, np.ndarray]]:
    """{action, state, privileged} -> {mean, std, min, max} the policy normalises with (privileged only where the
    cache holds it): the cache's statistics, or with `episodes` (TrainConfig.episodes) those of these episodes'
    frames, validation episodes included as in the cache's. A policy trained on a few demonstrations of a larger
    cache must not know the others' ranges."""
    keys = [key for key in ("action", "state", "privileged") if f"frames/{key}" in root]
    if not episodes:
        return {key: {stat: root[f"stats/{key}/{stat}"][:] for stat in ("mean", "std", "min", "max")} for key in keys}
    rows = episode_frame_rows(root, episodes)
    return {key: frame_stats(root[f"frames/{key}"][:][rows]) for key in keys}


def episode_frame_rows(root: zarr.Group, episodes: tuple[int, ...]) -> np.ndarray:
    """Rows of frames/* and cameras/* of the dataset episodes `episodes` (all when empty), in cache order."""
    starts, lengths = root["episodes/start"][:], root["episodes/length"][:]
    used = episode_positions(root["episodes/index"][:], episodes)
    return np.concatenate([np.arange(starts[e], starts[e] + lengths[e]) for e in used])


def box_stats(root: zarr.Group, policy: PolicyConfig, episodes: tuple[int, ...]) -> dict[tuple[int, str], dict[str, np.ndarray]]:
    """(camera index, level) -> {mean, std, min, max} (4,) of the valid boxes of the object and part slots the
    policy reads, over the frames of `episodes` (all when empty), for PolicyConfig.box_normalization."""
    rows = episode_frame_rows(root, episodes)
    stats = {}
    for i, cam in enumerate(policy.cameras):
        for level, prefix in (("objects", "object"), ("parts", "part")):
            if level not in cam.levels:
                continue
            boxes = root[field_path(cam.key, f"{prefix}_box")][:][rows]  # (T, n, 4)
            valid = root[field_path(cam.key, f"{prefix}_valid")][:][rows]  # (T, n)
            if policy.object_slots:
                m = policy.parts_per_object
                slots = list(policy.object_slots) if level == "objects" else [k * m + j for k in policy.object_slots for j in range(m)]
                boxes, valid = boxes[:, slots], valid[:, slots]
            chosen = boxes[valid]  # (N, 4)
            stats[(i, level)] = frame_stats(chosen if len(chosen) else np.zeros((1, 4), np.float32))
    return stats


def action_targets(starts: np.ndarray, lengths: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """For every frame row t, the rows of its H target actions and which of them are padding.

    Targets never cross an episode's end: past it, the last action of the episode is repeated and marked as
    padding (excluded from the loss), as in LeRobot's ACT. Returns (T, H) int64 rows and (T, H) bool.
    Rows are the episodes' frames back to back, in order, as the cache layout stores them.
    """
    ends = np.repeat(starts + lengths - 1, lengths)  # (T,) last row of each frame's episode
    wanted = np.arange(len(ends))[:, None] + np.arange(horizon)[None]  # (T, H)
    return np.minimum(wanted, ends[:, None]), wanted > ends[:, None]


def available_memory() -> int:
    """Bytes of memory available to this process (Linux MemAvailable, else free pages)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


class BatchOrder:
    """The order of training frames: blocks of consecutive frames shuffled, then frames shuffled within windows.

    Each epoch permutes the blocks (runs of at most `block_frames` consecutive frames of the training
    episodes), groups them into windows of `shuffle_blocks` blocks and permutes the frames of each window, all
    from a generator seeded by (seed, epoch). Batch s is frames [s*B, (s+1)*B) of the endless concatenation of
    epochs. Streaming reads one window at a time in contiguous runs; with the whole training set in one window
    (shuffle_blocks x block_frames >= frames) this is a plain per-epoch permutation.
    """

    def __init__(self, rows: np.ndarray, seed: int, block_frames: int, shuffle_blocks: int) -> None:
        self.seed, self.shuffle_blocks, self.num_rows = seed, shuffle_blocks, len(rows)
        self.blocks = [b for run in contiguous_runs(np.sort(rows)) for b in np.array_split(run, -(-len(run) // block_frames))]

    def epoch(self, epoch: int) -> list[np.ndarray]:
        rng = np.random.default_rng([self.seed, epoch])
        perm = rng.permutation(len(self.blocks))
        windows = [np.concatenate([self.blocks[j] for j in perm[i:i + self.shuffle_blocks]]) for i in range(0, len(perm), self.shuffle_blocks)]
        return [rng.permutation(w) for w in windows]

    def windows(self, skip: int = 0) -> Iterator[np.ndarray]:
        """Endless windows of frame rows, starting `skip` frames into the stream."""
        epoch, skip = divmod(skip, self.num_rows)
        while True:
            for window in self.epoch(epoch):
                if skip < len(window):
                    yield window[skip:]
                skip = max(0, skip - len(window))
            epoch += 1


def rank_rows(windows: Iterable[np.ndarray], batch_size: int, ranks: Ranks) -> Iterator[np.ndarray]:
    """The frames of this rank in each of `windows` (a frame stream starting at a batch boundary): its slice
    [rank x b, (rank + 1) x b) of every global batch of `batch_size` frames, b = batch_size / world_size.

    Cut into runs of b frames, the result is this rank's part of step s's global batch, for s = 0, 1, ...:
    the ranks' parts of a step put side by side are the single-process batch of that step, frame for frame,
    so a run on N processes trains on the same global batches as one process with the same seed (and the
    loss curves agree up to the order of floating-point sums). A window yields only the rows of this rank,
    so a streaming rank reads its share of the frames only.
    """
    share, offset = batch_size // ranks.world_size, 0
    for window in windows:
        slot = (offset + np.arange(len(window))) % batch_size // share  # (n,) the rank each frame goes to
        offset = (offset + len(window)) % batch_size
        mine = window[slot == ranks.rank]
        if len(mine):
            yield mine


class Prefetcher:
    """Runs an iterable in a daemon thread, up to `depth` items ahead; `close()` stops it."""

    _END = object()

    def __init__(self, iterable: Iterable, depth: int) -> None:
        self._queue: queue.Queue = queue.Queue(depth)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(iter(iterable),), daemon=True)
        self._thread.start()

    def _run(self, it: Iterator) -> None:
        try:
            for item in it:
                if not self._put(item):
                    return
            self._put(self._END)
        except BaseException as exc:  # handed to the consumer, which re-raises it
            self._put(exc)
        finally:
            getattr(it, "close", lambda: None)()

    def _put(self, item: Any) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def __iter__(self) -> "Prefetcher":
        return self

    def __next__(self) -> Any:
        item = self._queue.get()
        if item is self._END:
            raise StopIteration
        if isinstance(item, BaseException):
            raise item
        return item

    def close(self) -> None:
        self._stop.set()
        self._thread.join()

    def __enter__(self) -> "Prefetcher":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class CacheData:
    """The frames of a cache as the policy reads them, split by episode into training and validation.

    With `ranks` of a data-parallel run, the training and validation batches are this process's share
    (rank_rows; every world_size-th validation batch).
    """

    def __init__(self, root: zarr.Group, policy: PolicyConfig, cfg: TrainConfig, ranks: Ranks = Ranks()) -> None:
        self.cfg, self.ranks = cfg, ranks
        # (camera, SlotTree field) -> zarr path of every per-camera array the policy reads.
        self.paths = {
            (cam.key, name): field_path(cam.key, name)
            for cam in policy.cameras for level in cam.levels for name in LEVEL_FIELDS[level]
        }
        self.action = root["frames/action"][:]  # (T, A) float32
        self.state = root["frames/state"][:] if policy.state_dim else None  # (T, S)
        self.privileged = root["frames/privileged"][:] if policy.privileged_dim else None  # (T, E)
        starts, lengths = root["episodes/start"][:], root["episodes/length"][:]
        self.target_rows, self.target_pad = action_targets(starts, lengths, policy.horizon)  # (T, H), (T, H)
        used = episode_positions(root["episodes/index"][:], cfg.episodes)  # positions of the episodes to use
        train_pos, val_pos = split_episodes(len(used), cfg.val_fraction, cfg.seed)
        train_eps, val_eps = used[train_pos], used[val_pos]
        rows_of = lambda eps: np.concatenate([np.arange(starts[e], starts[e] + lengths[e]) for e in eps]) if len(eps) else np.zeros(0, np.int64)
        self.train_episodes, self.val_episodes = train_eps, val_eps
        self.train_rows, val_rows = rows_of(train_eps), rows_of(val_eps)
        self.val_rows = val_rows[np.unique(np.linspace(0, len(val_rows) - 1, cfg.val_frames).round().astype(int))] if len(val_rows) > cfg.val_frames else val_rows
        self.order = BatchOrder(self.train_rows, cfg.seed, cfg.block_frames, cfg.shuffle_blocks)
        B = cfg.batch_size
        # (rows of each validation batch of this rank): batches of B frames, dealt out to the ranks in turn.
        self.own_val_batches = [self.val_rows[i:i + B] for i in range(0, len(self.val_rows), B)][ranks.rank::ranks.world_size]

        # The processes of one machine each hold a copy in memory and share its cores.
        self.bytes = sum(root[p].nbytes for p in self.paths.values())
        self.in_memory = cfg.load == "memory" or (cfg.load == "auto" and self.bytes * ranks.local_world_size < available_memory() // 2)
        workers = default_workers() // ranks.local_world_size if cfg.read_workers < 0 else cfg.read_workers
        self.reader = RowReader(cfg.cache, workers)
        # In memory: every frame's slots. Streamed: only the slots of this rank's validation frames (val_slots).
        self.memory = self.reader.read(self.paths, np.arange(len(self.action))) if self.in_memory else None
        own_val = np.concatenate(self.own_val_batches) if self.own_val_batches else np.zeros(0, np.int64)
        self.val_slots = None if self.in_memory else self.reader.read(self.paths, own_val)
        if self.in_memory:
            self.close()

    def close(self) -> None:
        """Stop the reader processes (streaming needs them until training ends)."""
        self.reader.close()

    def __enter__(self) -> "CacheData":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def train_action_mean(self) -> torch.Tensor:
        """(A,) mean action of the training frames: the prediction of a policy that learned nothing."""
        return torch.from_numpy(self.action[self.train_rows].astype(np.float64).mean(0).astype(np.float32))

    def make_batch(self, rows: np.ndarray, slots: dict[tuple[str, str], np.ndarray]) -> Batch:
        """A batch of frame `rows` (CPU tensors), with `slots` the per-camera arrays of those rows."""
        trees: dict[str, dict[str, torch.Tensor]] = {}
        for (camera, name), value in slots.items():
            trees.setdefault(camera, {})[name] = torch.from_numpy(value)
        batch = {
            "trees": trees,
            "action": torch.from_numpy(self.action[self.target_rows[rows]]),  # (B, H, A)
            "action_is_pad": torch.from_numpy(self.target_pad[rows]),  # (B, H)
        }
        if self.state is not None:
            batch["state"] = torch.from_numpy(self.state[rows])  # (B, S)
        if self.privileged is not None:
            batch["privileged"] = torch.from_numpy(self.privileged[rows])  # (B, E)
        return batch

    def frames_batch(self, rows: np.ndarray) -> Batch:
        """A batch of any frame `rows`, in their order, for a loader that picks the frames itself (LeRobot's);
        streaming reads them from the cache now."""
        _, take = self._window(rows)
        return self.make_batch(rows, take(slice(None)))

    def _gather(self, rows: np.ndarray) -> dict[tuple[str, str], np.ndarray]:
        return {key: value[rows] for key, value in self.memory.items()}

    def _window(self, rows: np.ndarray) -> tuple[np.ndarray, Any]:
        """(rows, take) where take(slice) gives the slots of rows[slice]; streaming reads the window here."""
        if self.in_memory:
            return rows, lambda sl: self._gather(rows[sl])
        sorted_rows = np.sort(rows)
        loaded = self.reader.read(self.paths, sorted_rows)
        pos = np.searchsorted(sorted_rows, rows)  # window order -> position in sorted_rows
        return rows, lambda sl: {key: value[pos[sl]] for key, value in loaded.items()}

    def _batches(self, start_step: int) -> Iterator[Batch]:
        B = self.cfg.batch_size // self.ranks.world_size  # this rank's part of the global batch
        own = rank_rows(self.order.windows(start_step * self.cfg.batch_size), self.cfg.batch_size, self.ranks)
        windows = Prefetcher(map(self._window, own), depth=1)
        try:
            rows_parts, slot_parts, have = [], [], 0
            for rows, take in windows:
                pos = 0
                while pos < len(rows):
                    n = min(B - have, len(rows) - pos)
                    rows_parts.append(rows[pos:pos + n])
                    slot_parts.append(take(slice(pos, pos + n)))
                    pos, have = pos + n, have + n
                    if have == B:
                        slots = slot_parts[0] if len(slot_parts) == 1 else {k: np.concatenate([p[k] for p in slot_parts]) for k in slot_parts[0]}
                        yield self.make_batch(np.concatenate(rows_parts), slots)
                        rows_parts, slot_parts, have = [], [], 0
        finally:
            windows.close()

    def train_batches(self, start_step: int = 0, depth: int = 4) -> Prefetcher:
        """Endless training batches (this rank's parts of the global ones) from step `start_step` on, assembled
        `depth` ahead in a background thread."""
        return Prefetcher(self._batches(start_step), depth)

    def val_batches(self) -> Iterator[Batch]:
        """This rank's validation batches (of batch_size frames; all of them in one process), in order."""
        start = 0
        for rows in self.own_val_batches:
            slots = self._gather(rows) if self.in_memory else {k: v[start:start + len(rows)] for k, v in self.val_slots.items()}
            start += len(rows)
            yield self.make_batch(rows, slots)

