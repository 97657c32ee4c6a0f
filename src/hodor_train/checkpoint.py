"""Checkpoint and run-folder files: where they live, how they are written, what resume reads back.

```
RUN/config.json                 resolved run config: train, policy, cache provenance, episode split, command line,
                                processes (torchrun's world size; 1 without it)
RUN/metrics.jsonl               one JSON object per logged step; val_loss scores the checkpointed weights (the EMA
                                when on), val_raw_loss the raw ones (EMA runs only), ema_decay the EMA's decay
RUN/tb/                         TensorBoard event files
RUN/NOT_A_RESULT.txt            only for runs trained from a cache that is not for results (tiny-random)
RUN/checkpoints/step-N/         model.safetensors + config.json (see SlotTreePolicy.save_pretrained); the weights
                                are the moving average of hodor_train.ema unless the run was trained with --no-ema;
                                policy_{pre,post}processor.json, with which LeRobot loads it too (lerobot_files)
RUN/checkpoints/last/           the latest checkpoint, plus training_state/ for --resume:
    training_state/weights.safetensors the raw weights training continues from, when model.safetensors holds
                                       their moving average (absent with --no-ema and in runs older than the EMA)
    training_state/state.safetensors   optimizer moments (optimizer.<param>.<name>) and torch RNG states
    training_state/state.json          step, loop state, optimizer param groups, Python and NumPy RNG states
```
Everything is safetensors or JSON: no pickles. Checkpoints are written in a temporary folder moved into place
complete (hodor_schemas.files.replace_dir); JSON files are written atomically (write_json_atomic).
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from hodor_schemas import HodorError
from hodor_schemas.errors import describe
from hodor_schemas.files import read_json, write_json_atomic
from hodor_schemas.storage import HUB_ID

MODEL_NAME = "model.safetensors"
CONFIG_NAME = "config.json"
TRAINING_STATE = "training_state"
RAW_WEIGHTS = "weights.safetensors"
DAMAGED = "the checkpoint is damaged; pass another one of the run (checkpoints/step-N) or train it again"
"""The fix of every error about a checkpoint file that exists but cannot be read."""


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint folder, given either itself, a run folder (meaning the run's last checkpoint) or, where no
    such folder exists, a Hugging Face hub model id (`user/repo`, as lerobot's --policy.path takes it), resolved
    through huggingface_hub's cache (downloaded unless HF_HUB_OFFLINE=1)."""
    path = Path(path)
    for candidate in (path, path / "checkpoints" / "last"):
        if (candidate / MODEL_NAME).is_file() and (candidate / CONFIG_NAME).is_file():
            return candidate
    if not path.exists() and HUB_ID.fullmatch(str(path)):
        return _from_hub(str(path))
    if not path.exists():
        raise HodorError(f"checkpoint {path} does not exist: pass a run folder (`hodor train --out`), one of its checkpoints/*, "
                         "or a hub model id user/repo")
    raise HodorError(f"{path} holds no {MODEL_NAME} + {CONFIG_NAME}, nor checkpoints/last/: pass a run folder or a checkpoint folder")


def _from_hub(repo_id: str) -> Path:
    """The local snapshot of hub model `repo_id`'s policy files (LeRobot's and a hodor checkpoint's are the same)."""
    from huggingface_hub import snapshot_download  # the hub client only where a hub id is given
    from huggingface_hub.errors import HfHubHTTPError, LocalEntryNotFoundError, RepositoryNotFoundError

    try:
        folder = Path(snapshot_download(repo_id, allow_patterns=["*.json", "*.safetensors"]))
    except (LocalEntryNotFoundError, RepositoryNotFoundError, HfHubHTTPError, OSError) as exc:
        raise HodorError(f"checkpoint {repo_id} is no local folder and cannot be had from the hub ({describe(exc, 100)}): "
                         "pass a local run or checkpoint folder, or a hub model id you can reach") from None
    if not ((folder / MODEL_NAME).is_file() and (folder / CONFIG_NAME).is_file()):
        raise HodorError(f"hub model {repo_id} holds no {MODEL_NAME} + {CONFIG_NAME}: pass a model pushed by lerobot-train or hodor train")
    return folder


def read_tensors(path: Path) -> dict[str, torch.Tensor]:
    """A safetensors file's tensors; a missing or damaged file is a one-line HodorError."""
    try:
        return load_file(str(path))
    except Exception as exc:  # FileNotFoundError, SafetensorError (truncated or not safetensors)
        raise HodorError(f"{path} cannot be read ({describe(exc, 100)}): {DAMAGED}") from None


def load_weights(module: torch.nn.Module, path: Path) -> None:
    """Load a checkpoint's weights into `module`; weights of another architecture are a one-line HodorError."""
    tensors = read_tensors(path)
    try:
        module.load_state_dict(tensors)
    except RuntimeError as exc:  # missing, unexpected or differently shaped tensors
        raise HodorError(
            f"{path} holds the weights of another policy ({describe(exc, 100)}): its {CONFIG_NAME} and {MODEL_NAME} "
            "come from different checkpoints; pass a checkpoint folder as training wrote it"
        ) from None


def training_weights(checkpoint: Path) -> Path:
    """The file of the weights training continues from: the raw weights in training_state/ where
    model.safetensors holds their moving average, else model.safetensors itself (--no-ema, or a checkpoint
    written before the EMA, which then starts again from these weights)."""
    raw = checkpoint / TRAINING_STATE / RAW_WEIGHTS
    return raw if raw.is_file() else checkpoint / MODEL_NAME


def save_training_state(folder: Path, step: int, optimizer: torch.optim.Optimizer, loop: dict[str, Any],
                        raw: torch.nn.Module | None) -> None:
    """Everything beyond the checkpoint's weights that makes a resumed run continue exactly: the `raw` weights
    when the checkpoint holds others (their moving average), optimizer and RNG states, and `loop`, the training
    loop's own JSON state (for example its unlogged loss sum)."""
    folder.mkdir(parents=True, exist_ok=True)
    if raw is not None:
        save_file({k: v.detach().contiguous().cpu() for k, v in raw.state_dict().items()}, str(folder / RAW_WEIGHTS))
    opt = optimizer.state_dict()
    tensors = {f"optimizer.{i}.{name}": value.contiguous() for i, s in opt["state"].items() for name, value in s.items()}
    tensors["rng.torch"] = torch.get_rng_state()
    if torch.cuda.is_available():
        tensors["rng.cuda"] = torch.stack(torch.cuda.get_rng_state_all())
    save_file(tensors, str(folder / "state.safetensors"))
    np_state = np.random.get_state()
    write_json_atomic(folder / "state.json", {
        "step": step,
        "loop": loop,
        "param_groups": opt["param_groups"],
        "python_rng": [random.getstate()[0], list(random.getstate()[1]), random.getstate()[2]],
        "numpy_rng": [np_state[0], np_state[1].tolist(), *np_state[2:]],
    })


def load_training_state(folder: Path, optimizer: torch.optim.Optimizer) -> tuple[int, dict[str, Any]]:
    """Restore the optimizer and the RNGs saved by save_training_state; returns (step, loop state)."""
    if not (folder / "state.json").is_file():
        raise HodorError(f"{folder} is missing: the run cannot be resumed; start it again with `overwrite`")
    meta = read_json(folder / "state.json", DAMAGED)
    tensors = read_tensors(folder / "state.safetensors")
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        kind, *rest = key.split(".")
        if kind == "optimizer":
            state.setdefault(int(rest[0]), {})[rest[1]] = value
    groups = [{**g, "betas": tuple(g["betas"])} for g in meta["param_groups"]]
    optimizer.load_state_dict({"state": state, "param_groups": groups})
    torch.set_rng_state(tensors["rng.torch"])
    if "rng.cuda" in tensors and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(list(tensors["rng.cuda"]))
    version, internal, gauss = meta["python_rng"]
    random.setstate((version, tuple(internal), gauss))
    kind, keys, *rest = meta["numpy_rng"]
    np.random.set_state((kind, np.asarray(keys, np.uint32), *rest))
    return int(meta["step"]), meta["loop"]

