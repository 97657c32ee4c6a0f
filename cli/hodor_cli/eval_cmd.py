"""`hodor eval`: closed-loop evaluation of trained policies (or the scripted expert) in the simulator."""

import json
from dataclasses import replace
from pathlib import Path
from typing import Optional

import typer

from hodor_schemas.devices import resolve_device
from hodor_schemas.errors import HodorError

from .base import app
from .sim_cmd import check_env


@app.command("eval")
def eval_cmd(
    checkpoint: Optional[list[Path]] = typer.Option(None, help="Run folder (its last checkpoint) or checkpoint folder; with --chain, one per task in order."),
    expert: bool = typer.Option(False, "--expert", help="Evaluate the scripted expert instead of a policy."),
    chain: bool = typer.Option(False, "--chain", help="Zero-shot chaining: run the checkpoints' single-task policies (or, with --expert, the experts of the --task list) one after another in one episode."),
    env: str = typer.Option("kitchen", help="Simulated benchmark."),
    task: Optional[list[str]] = typer.Option(None, help="microwave, slide cabinet, hinge cabinet, light switch or bottom burner; with --chain --expert, one per task in order (a chain of checkpoints runs each one's own task)."),
    episodes: int = typer.Option(10, help="Episodes; episode i starts from seed + i."),
    seed: int = typer.Option(0, help="First episode seed (the same seed gives the expert and a policy the same starts)."),
    out: Path = typer.Option(..., help="JSON file to write the results to."),
    scene: str = typer.Option("ind", help="ind, or an out-of-distribution variant: kettle-moved, doors-open, recolored, distractors-combined."),
    layout: Optional[str] = typer.Option(None, help="fixed or random furniture placement (default: a policy's recording's layout; fixed for --expert)."),
    layout_range: Optional[float] = typer.Option(None, help="Random layout: furniture offset half-width in x and y, m (default: the recording's, or 0.08)."),
    video: Optional[Path] = typer.Option(None, help="Folder for one rollout video per episode."),
    max_steps: Optional[int] = typer.Option(None, help="Step cap (default: twice the expert's mean episode length)."),
    action_space: Optional[str] = typer.Option(None, help="--expert only: joint (default) or ee, the expert's end-effector labels executed by its controller after the reset's move to ready, as `hodor sim record --action-space ee` records them; a policy acts in its recording's."),
    num_envs: int = typer.Option(1, help="Environments stepped in lockstep, with one batched encoder and policy call per step; the outcomes do not depend on it (up to floating-point batching effects)."),
    device: str = typer.Option("auto", help="cpu, cuda, or auto."),
) -> None:
    """Run episodes in the simulator and report the success rate (or, with --chain, how far chains get)."""
    check_env(env)
    checkpoints, tasks = checkpoint or [], task or []
    if expert == bool(checkpoints):
        raise HodorError("pass either --checkpoint RUN or --expert")
    if chain and expert and len(tasks) < 2:
        raise HodorError("--chain --expert needs two or more --task, one per task in order")
    if chain and not expert and len(checkpoints) < 2:
        raise HodorError("--chain needs two or more --checkpoint runs, one per task")
    if chain and checkpoints and tasks:
        raise HodorError("a chain of checkpoints runs each checkpoint's own task: drop --task")
    if not chain and len(checkpoints) > 1:
        raise HodorError("several --checkpoint runs are only evaluated together with --chain")
    if not chain and len(tasks) > 1:
        raise HodorError("several --task are only evaluated together with --chain --expert")
    from hodor_sim.kitchen import check_task

    for name in tasks:
        check_task(name)
    if action_space is not None and not expert:
        raise HodorError("a policy acts in its recording's action space: drop --action-space (it is for --expert)")
    if action_space is not None and chain:
        raise HodorError("a chain of experts acts in joint velocities: drop --action-space")
    if episodes < 1:
        raise HodorError("--episodes must be at least 1")
    if num_envs < 1:
        raise HodorError("--num-envs must be at least 1")
    if chain and num_envs > 1:
        raise HodorError("a chain runs one environment: drop --num-envs")
    from tqdm import tqdm

    from hodor_bench.evaluate import ExpertAgent, evaluate, evaluate_chain

    if chain:
        if expert:
            env_config = _kitchen_config(tasks[0], scene, layout, layout_range, render=False)
            make_agents = lambda _env: [ExpertAgent(t) for t in tasks]  # noqa: E731
            stamps = None
        else:
            policies = [_load_policy(c, device) for c in checkpoints]
            tasks = [p["task"] for p in policies]
            configs = [_kitchen_config(tasks[0], scene, layout, layout_range, policy=p["policy"]) for p in policies]
            # A policy that reads no camera needs no frames, but the others of its chain may.
            configs = [replace(c, render=any(x.render for x in configs)) for c in configs]
            if any(c != configs[0] for c in configs):
                raise HodorError("the chained policies were trained with different cameras, image sizes, layouts or action spaces")
            if configs[0].action_space == "ee":
                raise HodorError("the chained policies act in the end-effector space, whose reset and controller are one "
                                 "task's: chain policies trained on joint-velocity recordings")
            env_config = configs[0]
            make_agents = lambda _env: [p["agent"] for p in policies]  # noqa: E731
            stamps = [p["stamp"] for p in policies]
        with tqdm(total=episodes, unit="episode", desc=f"chain {' -> '.join(tasks)}", dynamic_ncols=True) as bar:
            result = evaluate_chain(make_agents, tasks, env_config, episodes, seed, progress=lambda r: bar.update(1))
        report = {**result.as_dict(), "scene": scene, "layout": env_config.layout, "agent": "expert" if expert else "policy", "checkpoints": stamps}
        _write(out, report)
        typer.echo(f"chain {' -> '.join(tasks)} ({scene}): mean {report['mean_completed']:.2f} of {len(tasks)} tasks; "
                   + ", ".join(f"{k} done in {v:.0%}" for k, v in report["reached"].items()) + f"; wrote {out}")
        return

    if not tasks:
        raise HodorError("--task is required (microwave, slide cabinet, hinge cabinet, light switch or bottom burner)")
    task = tasks[0]
    stamp: dict = {"checkpoint": None, "for_results": True, "not_a_result": None}
    if expert:
        env_config = replace(_kitchen_config(task, scene, layout, layout_range, render=video is not None),
                             action_space=action_space or "joint")
        make_agent = lambda _env: ExpertAgent()  # noqa: E731
    else:
        loaded = _load_policy(checkpoints[0], device, task)
        env_config = _kitchen_config(task, scene, layout, layout_range, policy=loaded["policy"])
        make_agent = lambda _env: loaded["agent"]  # noqa: E731
        stamp = loaded["stamp"]
        if loaded["task"] != task:
            typer.echo(f"note: the policy was trained on {loaded['task']!r} and is evaluated on {task!r}", err=True)

    with tqdm(total=episodes, unit="episode", desc=f"eval {task} ({scene}, {env_config.layout})", dynamic_ncols=True) as bar:
        def progress(result):
            bar.update(1)
            bar.set_postfix(success=f"{result.successes}/{len(result.per_episode)}")

        result = evaluate(make_agent, env_config, episodes, seed, max_steps=max_steps, video_dir=video, progress=progress,
                          num_envs=num_envs)
    report = {**result.as_dict(), "agent": "expert" if expert else "policy", **stamp}
    _write(out, report)
    typer.echo(f"{task} ({scene}, {env_config.layout} layout): success {result.successes}/{episodes} = {result.success_rate:.2f}, "
               f"{result.wall_time_s:.0f} s; wrote {out}")
    if report["not_a_result"]:
        typer.echo(f"note: not a result: {report['not_a_result']}", err=True)


def _load_policy(checkpoint: Path, device: str, task: str | None = None) -> dict:
    """A policy loaded for evaluation (`hodor_bench.agents.PolicyCheckpoint`), its agent for `task` (default: the
    trained task), and its stamp."""
    from hodor_bench.agents import load_policy
    from hodor_train.checkpoint import resolve_checkpoint

    policy = load_policy(checkpoint, resolve_device(device))
    meta = policy.metadata
    return {
        "task": policy.task, "agent": policy.agent(task), "policy": policy,
        "stamp": {"checkpoint": str(resolve_checkpoint(checkpoint)), "for_results": bool(meta.get("for_results")),
                  "not_a_result": meta.get("not_a_result"), "trained_task": policy.task},
    }


def _write(out: Path, report: dict) -> None:
    from hodor_schemas.files import write_text_atomic

    write_text_atomic(out, json.dumps(report, indent=2))


def _kitchen_config(task: str, scene: str, layout: str | None, layout_range: float | None, policy=None, render: bool = True):
    """The evaluation env: rendered and laid out as the `policy`'s recording was, or, for the expert, with the
    defaults; a given `layout` or `layout_range` replaces the recording's or the default."""
    from dataclasses import replace

    from hodor_sim.kitchen import KitchenConfig

    config = policy.env_config(task, scene) if policy is not None else KitchenConfig(task=task, scene=scene, render=render, action_noise=0.0)
    given = {k: v for k, v in (("layout", layout), ("layout_range", layout_range)) if v is not None}
    return replace(config, **given)
