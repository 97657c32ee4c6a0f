"""Entry point of the `hodor` console script: runs the app and turns errors into one-line messages."""

import sys
import traceback

import typer

from hodor_schemas.errors import HodorError

from .base import app, state

# Command modules register their commands on `app` when imported.
from . import bench_cmd, diagnose_cmd, eval_cmd, inspect_cmd, precompute_cmd, sim_cmd, train_cmd  # noqa: E402,F401

# The exit status of a HodorError, something the user can fix (click exits usage errors 2 as well); any other
# exception exits 1.
HODOR_ERROR_EXIT = 2


def main() -> None:
    try:
        app(standalone_mode=False)
    except HodorError as exc:
        _fail(f"error: {exc}", exc, code=HODOR_ERROR_EXIT)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.TyperException as exc:  # usage errors: unknown option, missing or malformed value
        ctx = getattr(exc, "ctx", None)
        hint = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
        _fail(f"error: {exc.format_message()}{hint}", exc, code=exc.exit_code)
    except (typer.Abort, KeyboardInterrupt) as exc:
        _fail("interrupted: run the same command again to resume where it stopped", exc, code=130)
    except Exception as exc:  # an unexpected failure still gets one line; --debug shows where
        _fail(f"error: {type(exc).__name__}: {exc} (run with --debug for the traceback)", exc, code=1)


def _fail(message: str, exc: BaseException, code: int) -> None:
    if state["debug"] or "--debug" in sys.argv:
        traceback.print_exception(exc)
    print(message.splitlines()[0] if message else "error", file=sys.stderr)
    sys.exit(code)
