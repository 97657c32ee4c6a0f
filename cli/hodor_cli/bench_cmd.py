"""`hodor bench kitchen`: the paper's comparison of representations, reproduced in the Franka Kitchen."""

from dataclasses import replace
from pathlib import Path
from typing import Optional

import typer

from .base import app

bench_app = typer.Typer(help="Benchmarks that compare representations end to end.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")


@bench_app.command("kitchen")
def kitchen(
    profile: str = typer.Option("quick", help="quick (about 60 minutes on 2 CPU cores: the microwave, HODOR between the oracle and the blind policy), standard (planned for up to 8 hours: three tasks, 25 and 100 demonstrations, with the scene vector) or full (the paper's scale, for a large machine)."),
    out: Path = typer.Option(..., help="Folder for data, caches, runs, evaluations and the report; rerun to resume."),
    layout: Optional[str] = typer.Option(None, help="fixed or random furniture placement (default: the profile's, random); a rerun must keep the recordings' layout."),
    tasks: Optional[str] = typer.Option(None, help="Comma-separated tasks of the profile to run now (default: all of them); the report covers those. A later run on the same --out (or one holding a copy of its evals/) reuses every finished evaluation."),
) -> None:
    """Record, precompute, train and evaluate HODOR and its ablations; write results.json, results.md, success_vs_demos.png."""
    from hodor_bench.bench import get_profile, run_bench
    from hodor_bench.report import summary_lines

    from hodor_sim.furniture import check_layout

    chosen = get_profile(profile)
    if tasks is not None:
        chosen = chosen.only(tuple(t.strip() for t in tasks.split(",")))
    if layout is not None:
        chosen = replace(chosen, layout=check_layout(layout))
    results = run_bench(chosen, out, echo=typer.echo)
    typer.echo(f"wrote {out}/results.json, results.md and success_vs_demos.png")
    typer.echo("final checkpoints, mean over demonstration counts [95 % bootstrap interval]:")
    for line in summary_lines(results):
        typer.echo(line)
