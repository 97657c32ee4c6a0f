"""Reading rows of cache arrays, in this process or in worker processes.

Decoding is bound by one core per process (zarr spends about 0.2-0.3 ms of Python per chunk, and a finished
cache is packed into chunks of about 1 MiB along T), so worker processes read pieces of up to PIECE
consecutive rows in parallel. A cache on an object store is read the same way, through its fsspec store
(hodor_schemas.storage); each piece is then one request per chunk, made by the worker. This module imports NumPy,
zarr and fsspec only, so that workers start quickly.
"""

from __future__ import annotations

import functools
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from hodor_schemas.storage import locate

PIECE = 256
"""Consecutive rows read by one task."""


def default_workers() -> int:
    """Reader processes when none are asked for: the cores beyond two (kept for training), at most 8."""
    return min(8, max(0, (os.cpu_count() or 1) - 2))


def contiguous_runs(rows: np.ndarray) -> list[np.ndarray]:
    """Split sorted rows into maximal runs of consecutive rows."""
    return np.split(rows, np.flatnonzero(np.diff(rows) != 1) + 1) if len(rows) else []


@functools.cache
def _worker_array(cache: str, path: str) -> zarr.Array:
    # Opened once per worker process: opening reads the array's zarr.json, a request of its own on an object store.
    return zarr.open_array(locate(cache).store(read_only=True), path=path, mode="r")


def _read_piece(cache: str, path: str, start: int, stop: int) -> np.ndarray:
    return _worker_array(cache, path)[start:stop]


class RowReader:
    """Reads sorted rows of several arrays of one cache, one slice per piece of a contiguous run."""

    def __init__(self, cache: str | Path, workers: int) -> None:
        self.cache = str(cache)
        self.root = zarr.open_group(locate(cache).store(read_only=True), mode="r")
        self.pool = None
        if workers > 0:
            # Forked, as PyTorch's DataLoader workers are: spawn would re-import the caller's main module, which
            # fails from stdin or notebooks. Workers only read with NumPy and zarr (which resets its event loop
            # after a fork), and the first task makes all of them start now, before any prefetch thread runs.
            method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
            self.pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(method))
            self.pool.submit(int).result()

    def read(self, paths: dict[Any, str], rows: np.ndarray) -> dict[Any, np.ndarray]:
        pieces = [(int(run[i]), int(run[min(i + PIECE, len(run)) - 1]) + 1) for run in contiguous_runs(rows) for i in range(0, len(run), PIECE)]
        if not pieces:
            return {key: self.root[path][0:0] for key, path in paths.items()}
        if self.pool is None:
            return {key: np.concatenate([self.root[path][a:b] for a, b in pieces]) for key, path in paths.items()}
        futures = {key: [self.pool.submit(_read_piece, self.cache, path, a, b) for a, b in pieces] for key, path in paths.items()}
        return {key: np.concatenate([f.result() for f in fs]) for key, fs in futures.items()}

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(cancel_futures=True)
            self.pool = None
