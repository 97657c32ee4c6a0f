"""The names lerobot imports from accelerate.utils."""

import enum
import random

import numpy as np
import torch


class DistributedType(str, enum.Enum):
    NO = "NO"
    FSDP = "FSDP"


class DistributedDataParallelKwargs:
    def __init__(self, **kwargs) -> None:
        self.kwargs = kwargs


def set_seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
