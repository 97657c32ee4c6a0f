"""`hodor sim ...`: simulator commands (recording scripted demonstrations)."""

from pathlib import Path

import typer

from hodor_schemas.errors import HodorError

from .base import app

sim_app = typer.Typer(help="Simulated benchmarks: record scripted demonstrations as LeRobot datasets.", no_args_is_help=True)
app.add_typer(sim_app, name="sim")

ENVS = ("kitchen",)


def check_env(env: str) -> None:
    if env not in ENVS:
        raise HodorError(f"unknown env {env!r}: the simulated benchmark is {', '.join(ENVS)}")


@sim_app.command("record")
def record_cmd(
    env: str = typer.Option("kitchen", help="Simulated benchmark (kitchen: Franka Kitchen)."),
    task: str = typer.Option(..., help="microwave, slide cabinet, hinge cabinet, light switch or bottom burner."),
    episodes: int = typer.Option(..., help="Successful demonstrations to keep."),
    seed: int = typer.Option(0, help="Attempt k starts from seed + k."),
    out: Path = typer.Option(..., help="LeRobot dataset folder to create."),
    image_size: int = typer.Option(224, help="Square camera frames, pixels."),
    init_noise: float = typer.Option(0.05, help="Uniform noise half-width on the arm's initial joints (rad)."),
    action_noise: float = typer.Option(0.05, help="Gaussian noise on executed actions (the labels stay clean)."),
    layout: str = typer.Option("fixed", help="fixed (the furniture where the model puts it) or random (moved per episode)."),
    layout_range: float = typer.Option(0.08, help="Random layout: furniture offset half-width in x and y (m)."),
    action_space: str = typer.Option("joint", help="Labels: joint (the kitchen's 9 joint velocities) or ee (the end-effector target "
                                     "relative to the hand, 8, executed by the expert's Cartesian controller after a scripted move to "
                                     "the task's ready pose)."),
    max_attempts: int = typer.Option(None, help="Give up after this many attempts (default 3 x episodes + 5)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing folder at --out."),
) -> None:
    """Record scripted-expert demonstrations; only successful attempts are kept."""
    check_env(env)
    from tqdm import tqdm

    from hodor_sim.record import RecordConfig, record

    cfg = RecordConfig.for_task(task, episodes, max_attempts, seed=seed, image_size=image_size, init_noise=init_noise,
                                action_noise=action_noise, layout=layout, layout_range=layout_range,
                                action_space=action_space)
    with tqdm(total=episodes, unit="episode", desc=f"record {task}", dynamic_ncols=True) as bar:
        def progress(summary):
            bar.n = summary.kept
            bar.set_postfix(attempts=summary.attempts)
            bar.refresh()

        summary = record(cfg, out, overwrite=overwrite, progress=progress)
    typer.echo(
        f"dataset {out}: kept {summary.kept} of {summary.attempts} attempts (seeds {summary.seeds[0]}..{summary.seeds[-1]}), "
        f"{sum(summary.steps)} frames, {min(summary.steps)}-{max(summary.steps)} steps per episode"
    )
