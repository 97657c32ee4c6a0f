"""Benchmark of a cache on object storage: training samples per second streamed from an S3 store against local disk,
and the integrity listing that opening a cache for training makes.

Builds a packed synthetic cache shaped like a real one (two cameras, DINOv2-base widths, 4 objects of up to 8
parts, as scripts/timing/training.py does) on local disk, copies it to s3://BUCKET/bench/cache.zarr, then measures
on each copy in turn, `--rounds` times, so that both see the same load on a shared machine: the loader of `hodor
train --load stream` (`CacheData.train_batches`, training.loader_rate), and the listing of every chunk key that
`open_cache` checks before training reads the cache (hodor_schemas.integrity.chunk_damage, one listing per array,
no chunk read). Prints every round, the medians and the ratios S3 / local.

The store is the one the environment names, as for `hodor train --cache s3://...`: for a local S3-compatible
server start moto's first,

    .venv/bin/moto_server -H 127.0.0.1 -p 5555 &
    AWS_ENDPOINT_URL=http://127.0.0.1:5555 AWS_ACCESS_KEY_ID=x AWS_SECRET_ACCESS_KEY=x AWS_DEFAULT_REGION=us-east-1 \\
        .venv/bin/python scripts/timing/remote_cache.py [--bucket hodor-bench] [--episodes 10] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch
import zarr

from training import loader_rate  # scripts/ is the first entry of sys.path when a script runs
from hodor_schemas import locate, pack_cache
from hodor_schemas.integrity import chunk_damage
from hodor_testing.synthetic_cache import make_synthetic_cache


def listing(cache: str) -> tuple[float, int, int]:
    """(seconds, arrays, chunk keys) of the integrity listing of a cache (chunk_damage, as open_cache makes it)."""
    root = zarr.open_group(locate(cache).store(read_only=True), mode="r")
    start = time.perf_counter()
    damage = chunk_damage(root)
    seconds = time.perf_counter() - start
    assert not damage, damage
    arrays = [a for _, a in root.members(max_depth=None) if isinstance(a, zarr.Array)]
    keys = sum(math.prod(math.ceil(s / c) for s, c in zip(a.shape, a.chunks)) for a in arrays)
    return seconds, len(arrays), keys


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bucket", default="hodor-bench", help="bucket of the S3 copy (created when missing)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes of the synthetic cache (50 frames each)")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--rounds", type=int, default=3, help="measurements of each copy, alternating")
    parser.add_argument("--seconds", type=float, default=5.0, help="length of one measurement")
    parser.add_argument("--read-workers", type=int, default=-1, help="TrainConfig.read_workers (-1: one per core beyond two)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if not os.environ.get("AWS_ENDPOINT_URL"):
        parser.error("set AWS_ENDPOINT_URL (and credentials) to the S3 store to measure; see the module docstring")

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        local = make_synthetic_cache(Path(tmp) / "bench.zarr", lengths=(50,) * args.episodes, entities=("a", "b", "c", "d"),
                                     max_parts=8, scene_dim=768, slot_dim=768, mask_size=(4, 4))
        pack_cache(local)  # as precompute leaves a finished cache
        remote = locate(f"s3://{args.bucket}/bench/cache.zarr")
        if not remote.fs.exists(remote.bucket):
            remote.fs.mkdir(remote.bucket)
        remote.remove()
        remote.fs.put(str(local), remote.path, recursive=True)
        size = sum(f.stat().st_size for f in local.rglob("*") if f.is_file())
        print(f"synthetic cache: {args.episodes * 50} frames, {size / 2**20:.0f} MiB packed, copied to {remote} "
              f"({time.perf_counter() - start:.0f} s to write and copy)")

        rates: dict[str, list[float]] = {"local": [], "s3": []}
        lists: dict[str, list[float]] = {"local": [], "s3": []}
        for round_ in range(args.rounds):
            for name, cache in (("local", str(local)), ("s3", remote.url)):
                rates[name].append(loader_rate(cache, args.batch_size, "stream", args.seconds, args.read_workers))
                seconds, arrays, keys = listing(cache)
                lists[name].append(seconds)
            print(f"round {round_ + 1}: local {rates['local'][-1]:8.0f} samples/s, listing {lists['local'][-1]:.3f} s; "
                  f"s3 {rates['s3'][-1]:8.0f} samples/s, listing {lists['s3'][-1]:.3f} s")

    medians = {name: statistics.median(values) for name, values in rates.items()}
    listed = {name: statistics.median(values) for name, values in lists.items()}
    ratio = medians["s3"] / medians["local"]
    print(f"batch size {args.batch_size}, read workers {args.read_workers}, streamed; medians of {args.rounds} rounds of {args.seconds:.0f} s:")
    print(f"local disk: {medians['local']:8.0f} samples/s, integrity listing {listed['local']:.3f} s")
    print(f"S3 store:   {medians['s3']:8.0f} samples/s, integrity listing {listed['s3']:.3f} s  ({os.environ['AWS_ENDPOINT_URL']})")
    print(f"S3 / local: {ratio:.2f} (loader), {listed['s3'] / listed['local']:.1f} (listing of {keys} chunk keys in {arrays} arrays)")
    if args.json:
        args.json.write_text(json.dumps({"rounds": rates, "medians": medians, "s3_over_local": ratio, "batch_size": args.batch_size,
                                         "read_workers": args.read_workers, "episodes": args.episodes,
                                         "listing_rounds": lists, "listing_medians": listed, "chunk_keys": keys, "arrays": arrays,
                                         "endpoint": os.environ["AWS_ENDPOINT_URL"]}, indent=2) + "\n")


if __name__ == "__main__":
    main()
