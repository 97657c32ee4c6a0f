"""A single-process stand-in for Hugging Face Accelerate: the part of its API that lerobot-train calls, doing
what Accelerate does in one process without mixed precision. Tests put it on PYTHONPATH only where
accelerate is not installed, so that they run lerobot-train's own training loop."""

import contextlib

import torch

from .utils import DistributedType


class Accelerator:
    def __init__(self, *args, cpu: bool = False, **kwargs) -> None:
        self.device = torch.device("cpu" if cpu or not torch.cuda.is_available() else "cuda")
        self.is_main_process = True
        self.num_processes = 1
        self.distributed_type = DistributedType.NO

    def prepare(self, *objects):
        return objects if len(objects) > 1 else objects[0]

    def autocast(self):
        return contextlib.nullcontext()

    def backward(self, loss: torch.Tensor) -> None:
        loss.backward()

    def clip_grad_norm_(self, parameters, max_norm: float) -> torch.Tensor:
        return torch.nn.utils.clip_grad_norm_(parameters, max_norm)

    def unwrap_model(self, model, keep_fp32_wrapper: bool = True):
        return model

    def reduce(self, tensor, reduction: str = "mean"):
        return tensor

    def get_state_dict(self, model):
        return model.state_dict()

    def wait_for_everyone(self) -> None:
        pass

    def end_training(self) -> None:
        pass
