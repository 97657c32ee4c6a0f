"""The torch device a command runs on, from its `device` setting (torch is imported only when asked)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .errors import HodorError

if TYPE_CHECKING:
    import torch


def resolve_device(name: str) -> "torch.device":
    """`auto`: CUDA when available, else the CPU; any other name (`cpu`, `cuda`, `cuda:N`) as given.

    Raises HodorError, in one line, for a name torch does not know and for a CUDA device this machine lacks.
    """
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise HodorError(f"`device` {name!r} is not a device: use cpu, cuda, cuda:N or auto") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise HodorError(f"`device` {name}: no CUDA device is available here; use cpu")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        count = torch.cuda.device_count()
        raise HodorError(f"`device` {name}: this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}; pick one of them")
    return device
