"""The README's main job: the whole pipeline, offline, on an embedded default.

Plumbing only for now: a generated LeRobot dataset (drawn shapes), precomputed with the `tiny-random`
preset (randomly initialised models). Nothing it produces is a result.
"""

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

HODOR = str(Path(sys.executable).with_name("hodor"))


def run(*args: str) -> None:
    print(f"$ hodor {' '.join(args)}", flush=True)
    subprocess.run([HODOR, *args], check=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("demo-output"))
    args = parser.parse_args()
    out = args.out
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    start = time.time()

    from hodor_pre.toy_dataset import write_toy_dataset

    dataset = write_toy_dataset(out / "toy-dataset")
    print(f"wrote a generated LeRobot dataset to {dataset}")
    run("precompute", "--dataset", str(dataset), "--out", str(out / "cache.zarr"), "--preset", "tiny-random")
    print(f"\ndone in {time.time() - start:.0f} s; outputs in {out}/ (plumbing with random weights, not a result)")


if __name__ == "__main__":
    main()
