"""The Typer application that every command module registers itself on.

Heavy libraries (torch, transformers, segment_anything, mujoco) are imported inside command bodies so
that `hodor --help` stays instant.
"""

import typer

from hodor_schemas.errors import HodorError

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
    if spec is None:
        return None
    out: list[int] = []
    try:
        for part in spec.split(","):
            part = part.strip()
            if "-" in part:
                a, b = part.split("-")
                out += list(range(int(a), int(b) + 1))
            elif part:
                out.append(int(part))
    except ValueError:
        raise HodorError(f"--episodes {spec!r} is not a list like 0,2,5-7") from None
    return sorted(set(out))
