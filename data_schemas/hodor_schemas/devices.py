"""The torch device a command runs on, from its --device option (torch is imported only when asked)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .errors import HodorError

if TYPE_CHECKING:
    import torch


def resolve_device(name: str) -> "torch.device":
    """`auto`: CUDA when available, else the CPU; any other name (`cpu`, `cuda`, `cuda:N`) as given.

    Raises HodorError, in one line, for a CUDA device on a machine without one.
    """
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise HodorError(f"--device {name}: no CUDA device is available here; use --device cpu")
    return device
