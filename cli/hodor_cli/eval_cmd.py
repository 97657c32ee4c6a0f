"""`hodor eval`: closed-loop evaluation of a trained policy (or the scripted expert) in the simulator."""

import json
from pathlib import Path
from typing import Optional

import typer

from hodor_schemas.errors import HodorError

from .base import app
from .precompute_cmd import resolve_device
from .sim_cmd import check_env


@app.command("eval")
def eval_cmd(
    checkpoint: Optional[Path] = typer.Option(None, help="Run folder (its last checkpoint) or checkpoint folder."),
    expert: bool = typer.Option(False, "--expert", help="Evaluate the scripted expert instead of a policy."),
    env: str = typer.Option("kitchen", help="Simulated benchmark."),
    task: str = typer.Option(..., help="microwave, slide cabinet, hinge cabinet, light switch or bottom burner."),
    episodes: int = typer.Option(10, help="Episodes; episode i starts from seed + i."),
    seed: int = typer.Option(0, help="First episode seed (the same seed gives the expert and a policy the same starts)."),
    out: Path = typer.Option(..., help="JSON file to write the results to."),
    scene: str = typer.Option("ind", help="ind, or an out-of-distribution variant (see hodor_sim.scenes)."),
    video: Optional[Path] = typer.Option(None, help="Folder for one rollout video per episode."),
    max_steps: Optional[int] = typer.Option(None, help="Step cap (default: twice the expert's mean episode length)."),
    device: str = typer.Option("auto", help="cpu, cuda, or auto."),
) -> None:
    """Run episodes in the simulator and report the success rate."""
    check_env(env)
    if expert == (checkpoint is not None):
        raise HodorError("pass either --checkpoint RUN or --expert")
    if episodes < 1:
        raise HodorError("--episodes must be at least 1")
    from tqdm import tqdm

    from hodor_sim.evaluate import ExpertAgent, PolicyAgent, evaluate
    from hodor_sim.kitchen import TASKS, CameraConfig, KitchenConfig
    from hodor_sim.objects import TASK_TEXT

    if task not in TASKS:
        raise HodorError(f"unknown task {task!r}: choose one of {', '.join(TASKS)}")
    stamp: dict = {"checkpoint": None, "for_results": True, "not_a_result": None}
    if expert:
        env_config = _kitchen_config(KitchenConfig, task, scene, render=video is not None)
        make_agent = ExpertAgent
    else:
        from hodor_pre.online import OnlineEncoder
        from hodor_train.checkpoint import resolve_checkpoint
        from hodor_train.policy import HodorPolicy

        dev = resolve_device(device)
        policy = HodorPolicy.from_pretrained(checkpoint, device=dev)
        meta = policy.metadata
        sim = (meta.get("encoder") or {}).get("simulator")
        if not sim:
            raise HodorError(f"{checkpoint} was not trained on a simulator recording: `hodor eval` needs one made by `hodor sim record`")
        camera = CameraConfig(**{k: v for k, v in sim["camera"].items() if k != "type"})
        env_config = _kitchen_config(KitchenConfig, task, scene, render=True, image_size=sim["image_size"], camera=camera,
                                     init_noise=sim["init_noise"])
        encoder = OnlineEncoder(meta["encoder"], device=dev)
        make_agent = lambda _env: PolicyAgent(policy, encoder, TASK_TEXT[task])  # noqa: E731
        stamp = {"checkpoint": str(resolve_checkpoint(checkpoint)), "for_results": bool(meta.get("for_results")),
                 "not_a_result": meta.get("not_a_result"), "trained_task": sim["task"]}
        if sim["task"] != task:
            typer.echo(f"note: the policy was trained on {sim['task']!r} and is evaluated on {task!r}", err=True)

    with tqdm(total=episodes, unit="episode", desc=f"eval {task} ({scene})", dynamic_ncols=True) as bar:
        def progress(result):
            bar.update(1)
            bar.set_postfix(success=f"{result.successes}/{len(result.per_episode)}")

        result = evaluate(make_agent, env_config, episodes, seed, max_steps=max_steps, video_dir=video, progress=progress)
    report = {**result.as_dict(), "agent": "expert" if expert else "policy", **stamp}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".partial")
    tmp.write_text(json.dumps(report, indent=2))
    tmp.replace(out)
    typer.echo(f"{task} ({scene}): success {result.successes}/{episodes} = {result.success_rate:.2f}, "
               f"{result.wall_time_s:.0f} s; wrote {out}")
    if report["not_a_result"]:
        typer.echo(f"note: not a result: {report['not_a_result']}", err=True)


def _kitchen_config(cls, task: str, scene: str, **kwargs):
    try:
        return cls(task=task, scene=scene, action_noise=0.0, **kwargs)
    except ValueError as exc:
        raise HodorError(str(exc)) from None
