"""The Typer application that every command module registers itself on.

Heavy libraries (torch, transformers, segment_anything, mujoco) are imported inside command bodies so
that `hodor --help` stays instant.
"""

import typer

from .options import parse_ints

app = typer.Typer(
    name="hodor",
    help="HODOR: hierarchical object slot trees for visuomotor policies on LeRobot datasets.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)

state = {"debug": False}


@app.callback()
def _root(debug: bool = typer.Option(False, "--debug", help="Show full tracebacks on errors.")) -> None:
    state["debug"] = debug


def parse_episodes(spec: str | None) -> list[int] | None:
    """'0,2,5-7' -> [0, 2, 5, 6, 7]; None -> None (all episodes)."""
    return None if spec is None else sorted(set(parse_ints(spec, "--episodes")))
