"""The report of some of a bench profile's runs, from their evaluations alone: a profile run in slices (`hodor
bench kitchen --tasks`, stopped before its end) read before every run has finished, with the bench's own
statistics (hodor_bench.report). Every (task, representation, demonstration count, seed) asked for must have
its evaluation JSON in BENCH/evals, made from the profile's starts (or those given with --starts).

    python scripts/experiments/bench_report.py BENCH OUT --profile standard --tasks microwave --demos 100
    python scripts/experiments/bench_report.py docs/standard-run/tuning-starts OUT --starts 100000 25   # the first evaluations
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from dataclasses import replace
from pathlib import Path

from hodor_bench.bench import check_starts, get_profile
from hodor_schemas import HodorError
from hodor_bench.report import summary_lines, write_report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bench", type=Path, help="the bench's --out, or a folder holding a copy of its evals/")
    parser.add_argument("out", type=Path, help="folder for results.json, results.md and success_vs_demos.png")
    parser.add_argument("--profile", default="standard")
    parser.add_argument("--tasks", nargs="+", help="some of the profile's tasks (default: all)")
    parser.add_argument("--demos", type=int, nargs="+", help="some of the profile's demonstration counts (default: all)")
    parser.add_argument("--starts", type=int, nargs=2, metavar=("SEED", "COUNT"),
                        help="the evaluations' first seed and number of starts, where not the profile's")
    args = parser.parse_args()

    profile = get_profile(args.profile)
    if args.tasks:
        profile = profile.only(tuple(args.tasks))
    if args.demos:
        profile = replace(profile, demo_counts=tuple(n for n in profile.demo_counts if n in args.demos))
    if args.starts:
        profile = replace(profile, eval_seed=args.starts[0], rollouts=args.starts[1])
    runs = profile.runs()
    missing = [r.eval_path(args.bench) for r in runs if not r.eval_path(args.bench).is_file()]
    if missing:
        raise SystemExit(f"{len(missing)} evaluations are not there yet, for example {missing[0]}")
    try:
        for r in runs:
            check_starts(r.eval_path(args.bench), profile)
    except HodorError as error:
        raise SystemExit(f"error: {error}; to report them as they are, pass --starts with their seed and count") from None
    evals = [json.loads(r.eval_path(args.bench).read_text()) for r in runs]
    timings = args.bench / "timings.json"
    args.out.mkdir(parents=True, exist_ok=True)
    command = " ".join(shlex.quote(part) for part in ["python", *sys.argv])
    results = write_report(profile, evals, args.out, json.loads(timings.read_text()) if timings.is_file() else {}, command)
    print("\n".join(summary_lines(results)))
    print(f"wrote {args.out}/results.json and results.md")


if __name__ == "__main__":
    main()
