"""`hodor bench kitchen`: the paper's comparison of representations, reproduced in the Franka Kitchen."""

from pathlib import Path

import typer

from .base import app

bench_app = typer.Typer(help="Benchmarks that compare representations end to end.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")


@bench_app.command("kitchen")
def kitchen(
    profile: str = typer.Option("quick", help="quick (about an hour on 2 CPU cores) or full (the paper's scale, for a large machine)."),
    out: Path = typer.Option(..., help="Folder for data, caches, runs, evaluations and the report; rerun to resume."),
) -> None:
    """Record, precompute, train and evaluate HODOR and its ablations; write results.json, results.md, success_vs_demos.png."""
    from hodor_sim.bench import get_profile, run_bench

    results = run_bench(get_profile(profile), out, echo=typer.echo)
    typer.echo(f"wrote {out}/results.json, results.md and success_vs_demos.png")
    for row in results["pooled"]:
        typer.echo(f"{row['task']} {row['scene']:>22}  {row['representation']:<22} {row['rate']:.2f} "
                   f"[{row['ci95'][0]:.2f}, {row['ci95'][1]:.2f}] ({row['successes']}/{row['trials']})")
