"""Benchmark of `hodor train`: loader samples per second against training steps per second.

Builds a synthetic cache shaped like a real one (two cameras, DINOv2-base widths, 4 objects of up to 8
parts) unless --cache is given, then measures
- the loader: training batches per second from `CacheData`, in memory and streamed;
- training: steps per second of the real training loop for the paper's two heads (concat with hidden
  [512, 256, 128], cls with hidden [1024, 1024]);
and prints each head's headroom, loader samples/s divided by the samples/s training consumes (above 1: the
loader is not what limits training), and the concat/cls step-rate ratio.

    .venv/bin/python scripts/timing/training.py [--cache C] [--device auto] [--batch-size 64] [--steps 40] [--threads N]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from hodor_schemas import pack_cache, spec_from_cache
from hodor_testing.synthetic_cache import make_synthetic_cache
from hodor_train.config import TrainConfig, policy_config_for_cache
from hodor_train.data import CacheData, open_training_cache
from hodor_train.train import train


def loader_rate(cache: str | Path, batch_size: int, load: str, seconds: float, read_workers: int = -1) -> float:
    """Training samples per second the loader delivers (after its first batch) from a cache path or URL."""
    root = open_training_cache(cache)
    cfg = TrainConfig(cache=str(cache), out="unused", batch_size=batch_size, load=load, read_workers=read_workers)
    data = CacheData(root, policy_config_for_cache(spec_from_cache(root)), cfg)
    with data.train_batches(0) as batches:
        next(batches)
        start, n = time.perf_counter(), 0
        while time.perf_counter() - start < seconds:
            next(batches)
            n += 1
    return n * batch_size / (time.perf_counter() - start)


def train_rate(cache: Path, out: Path, head: str, batch_size: int, steps: int, device: str) -> float:
    """Steps per second of the training loop over steps 2..steps (the first step pays for warm-up)."""
    root = open_training_cache(cache)
    policy_cfg = policy_config_for_cache(spec_from_cache(root), head=head)
    cfg = TrainConfig(cache=str(cache), out=str(out), steps=steps, batch_size=batch_size, log_every=steps, val_every=steps,
                      save_every=steps, device=device, val_frames=batch_size)
    train(cfg, policy_cfg, overwrite=True, progress=False, log=lambda message: None)
    return json.loads((out / "metrics.jsonl").read_text().splitlines()[-1])["steps_per_s"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", type=Path, help="benchmark this cache instead of a synthetic one")
    parser.add_argument("--episodes", type=int, default=20, help="episodes of the synthetic cache (50 frames each)")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--steps", type=int, default=40, help="training steps per head")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--loader-seconds", type=float, default=5.0)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cache = args.cache
        if cache is None:
            start = time.perf_counter()
            cache = make_synthetic_cache(tmp / "bench.zarr", lengths=(50,) * args.episodes, entities=("a", "b", "c", "d"),
                                         max_parts=8, scene_dim=768, slot_dim=768, mask_size=(4, 4))
            pack_cache(cache)  # as precompute leaves a finished cache
            print(f"synthetic cache: {args.episodes * 50} frames, 2 cameras, K=4, M=8, D=768 ({time.perf_counter() - start:.0f} s to write)")
        figures: dict[str, float] = {}
        for load in ("memory", "stream"):
            figures[f"loader_{load}_samples_per_s"] = loader_rate(cache, args.batch_size, load, args.loader_seconds)
        for head in ("concat", "cls"):
            figures[f"train_{head}_steps_per_s"] = train_rate(cache, tmp / f"run-{head}", head, args.batch_size, args.steps, args.device)
            figures[f"headroom_{head}"] = figures["loader_memory_samples_per_s"] / (figures[f"train_{head}_steps_per_s"] * args.batch_size)
        figures["concat_over_cls_steps"] = figures["train_concat_steps_per_s"] / figures["train_cls_steps_per_s"]

    print(f"batch size {args.batch_size}, device {args.device}, {torch.get_num_threads()} CPU threads")
    print(f"loader, in memory:  {figures['loader_memory_samples_per_s']:10.0f} samples/s")
    print(f"loader, streamed:   {figures['loader_stream_samples_per_s']:10.0f} samples/s")
    for head in ("concat", "cls"):
        steps = figures[f"train_{head}_steps_per_s"]
        print(f"train, head {head:6s}: {steps:10.2f} steps/s = {steps * args.batch_size:8.0f} samples/s; "
              f"loader headroom {figures[f'headroom_{head}']:.1f}x")
    print(f"concat / cls steps per second: {figures['concat_over_cls_steps']:.2f}")
    if args.json:
        args.json.write_text(json.dumps({**figures, "batch_size": args.batch_size, "device": args.device, "threads": torch.get_num_threads()}, indent=2) + "\n")


if __name__ == "__main__":
    main()
