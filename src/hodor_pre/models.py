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

TINY = "tiny-random"

DINOV2_BASE = "facebook/dinov2-base"
GROUNDING_DINO_TINY = "IDEA-Research/grounding-dino-tiny"
OWLV2_BASE = "google/owlv2-base-patch16-ensemble"
MOBILENET_V2 = "mobilenet_v2-imagenet"

@dataclass(frozen=True)
class Provenance:
    """What a cache records of a model so that it can be traced and rebuilt."""

    id: str
    """Hub id, local path, `tiny-random`, or a named offline checkpoint."""
    revision: str | None = None
    """Hub commit hash when known."""
    sha256: str | None = None
    """Checksum of the weight file for file checkpoints."""
    seed: int | None = None
    """Initialisation seed of a `tiny-random` model."""

    def as_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if v is not None}


def file_sha256(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def model_dir() -> Path:
    """Where downloaded checkpoints that have no hub id (SAM) are looked for: $HODOR_MODEL_DIR or ~/.cache/hodor."""
    return Path(os.environ.get("HODOR_MODEL_DIR", Path.home() / ".cache" / "hodor"))


def hf_from_pretrained(cls, name: str, what: str, **kwargs):
    """`cls.from_pretrained(name)` with a one-line error when the model is neither on disk nor reachable."""
    try:
        return cls.from_pretrained(name, **kwargs)
    except (OSError, ValueError) as exc:
        raise HodorError(
            f"cannot load {what} {name!r} ({describe(exc, 160)}): "
            "pass a local directory with the weights, or run where the Hugging Face hub is reachable"
        ) from None


def hf_provenance(model, name: str) -> Provenance:
    revision = getattr(model.config, "_commit_hash", None)
    return Provenance(id=name, revision=revision)


def build_tiny(seed: int, builder):
    """Run `builder()` under a fixed torch seed (tiny-random weights are a function of the seed)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return builder()
