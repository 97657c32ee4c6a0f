"""Model registry helpers: every foundation model is named by a hub id or a local path and loaded with the real
library call; `tiny-random` builds a small randomly initialised model of the same class from a config.

The tiny models exist for tests and smoke runs only. They go through the same adapters as the real ones
(`Backbone`, `FrameSegmenter`, `Detector`), so a test exercises the code a real run executes.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import torch

from hodor_schemas import HodorError
from hodor_schemas.errors import describe


@dataclass(frozen=True)
class Provenance:
    """What a cache records of a model so that it can be traced and rebuilt."""

    id: str
    """Hub id, local path, `tiny-random`, or a named offline checkpoint."""
    revision: str | None = None
    """Hub commit of the snapshot loaded, or `local` for a local directory (then `sha256` is of its weights)."""
    sha256: str | None = None
    """Checksum of the weight file for file checkpoints (of the weight files in name order for a directory)."""
    seed: int | None = None
    """Initialisation seed of a `tiny-random` model."""

    def as_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if v is not None}


def file_sha256(path: str | Path) -> str:
    return files_sha256([Path(path)])


def files_sha256(paths: list[Path]) -> str:
    """sha256 of the files' bytes read one after the other (of the file itself, for one file)."""
    digest = hashlib.sha256()
    for path in paths:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def model_dir() -> Path:
    """Where downloaded checkpoints that have no hub id (SAM) are looked for: $HODOR_MODEL_DIR or ~/.cache/hodor."""
    return Path(os.environ.get("HODOR_MODEL_DIR", Path.home() / ".cache" / "hodor"))


def hub_offline() -> bool:
    """Whether HF_HUB_OFFLINE forbids downloads (read as the Hugging Face hub client reads it)."""
    return os.environ.get("HF_HUB_OFFLINE", "").upper() in ("1", "ON", "YES", "TRUE")


def hf_from_pretrained(cls, name: str, what: str, **kwargs):
    """`cls.from_pretrained(name)` with a one-line error when the model is neither on disk nor reachable."""
    try:
        return cls.from_pretrained(name, **kwargs)
    except (OSError, ValueError) as exc:
        raise HodorError(
            f"cannot load {what} {name!r} ({describe(exc, 160)}): "
            "pass a local directory with the weights, or run where the Hugging Face hub is reachable"
        ) from None


def hf_provenance(name: str) -> Provenance:
    """Which files `from_pretrained(name)` loaded: for a local directory `local` and the sha256 of its weights, for
    a hub id the commit of its snapshot in the Hugging Face cache (transformers 5 no longer reports the commit)."""
    local = Path(name)
    if local.is_dir():
        # A directory holds safetensors or, for older checkpoints, .bin weights; from_pretrained prefers safetensors.
        weights = sorted(local.glob("*.safetensors")) or sorted(local.glob("*.bin"))
        return Provenance(id=name, revision="local", sha256=files_sha256(weights))
    return Provenance(id=name, revision=hub_snapshot_commit(name))


def hub_snapshot_commit(repo_id: str) -> str:
    """The commit of the cached snapshot that the hub id resolves to (`.../snapshots/<commit>/config.json`), the one
    from_pretrained has just loaded or downloaded."""
    from huggingface_hub import try_to_load_from_cache

    found = try_to_load_from_cache(repo_id, "config.json")
    snapshot = Path(found).parent if isinstance(found, str) else None
    if snapshot is None or snapshot.parent.name != "snapshots":
        raise HodorError(f"{repo_id!r} loaded but its snapshot is not in the Hugging Face cache: pass a local directory instead")
    return snapshot.name


def build_tiny(seed: int, builder):
    """Run `builder()` under a fixed torch seed (tiny-random weights are a function of the seed)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return builder()
