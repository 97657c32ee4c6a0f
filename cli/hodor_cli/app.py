"""Entry point of the `hodor` console script: runs the app and turns errors into one-line messages."""

import errno
import sys
import traceback

import typer

from hodor_schemas.errors import HodorError, name_settings

from .base import app, state

# Command modules register their commands on `app` when imported.
from . import bench_cmd, diagnose_cmd, eval_cmd, inspect_cmd, precompute_cmd, sim_cmd, train_cmd  # noqa: E402,F401

# The exit status of a HodorError, something the user can fix (click exits usage errors 2 as well); any other
# exception exits 1.
HODOR_ERROR_EXIT = 2
INTERRUPTED = 130  # as a shell reports a command ended by SIGINT
INTERRUPTED_LINE = "interrupted: run the same command again to resume where it stopped"


def main() -> None:
    try:
        code = app(standalone_mode=False)
    except HodorError as exc:
        _fail(f"error: {name_settings(str(exc), _flags())}", exc, code=HODOR_ERROR_EXIT)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.TyperException as exc:  # usage errors: unknown option, missing or malformed value
        ctx = getattr(exc, "ctx", None)
        hint = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
        _fail(f"error: {exc.format_message()}{hint}", exc, code=exc.exit_code)
    except (typer.Abort, KeyboardInterrupt) as exc:
        _fail(INTERRUPTED_LINE, exc, code=INTERRUPTED)
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):  # a write's error rarely carries its file: name the output
            where = exc.filename or _option("--out") or "the output"
            _fail(f"error: no space left on the disk of {where}: free some there (df -h), then run the same command again to "
                  "resume", exc, code=1)
        _unexpected(exc)
    except Exception as exc:
        _unexpected(exc)
    # Click turns Ctrl-C inside a command into an exit status of 130, returned, not raised, outside standalone mode.
    if code == INTERRUPTED:
        _fail(INTERRUPTED_LINE, None, code=INTERRUPTED)
    if isinstance(code, int) and code:
        sys.exit(code)


def _unexpected(exc: BaseException) -> None:
    """An unexpected failure still gets one line; --debug shows where."""
    _fail(f"error: {type(exc).__name__}: {exc} (run with --debug for the traceback)", exc, code=1)


def _flags() -> dict[str, str]:
    """Parameter name -> option (`image_size` -> `--image-size`) of the command the command line runs."""
    command = typer.main.get_command(app)
    for word in (arg for arg in sys.argv[1:] if not arg.startswith("-")):
        sub = getattr(command, "commands", {}).get(word)
        if sub is None:
            break
        command = sub
    return {p.name: p.opts[0] for p in command.params if p.opts and p.opts[0].startswith("--")}


def _option(name: str) -> str | None:
    """The value of option `name` in the command line (`--out X` or `--out=X`), if given."""
    args = sys.argv[1:]
    for i, arg in enumerate(args):
        if arg == name and i + 1 < len(args):
            return args[i + 1]
        if arg.startswith(f"{name}="):
            return arg.split("=", 1)[1]
    return None


def _fail(message: str, exc: BaseException | None, code: int) -> None:
    if exc is not None and (state["debug"] or "--debug" in sys.argv):
        traceback.print_exception(exc)
    print(message.splitlines()[0] if message else "error", file=sys.stderr)
    sys.exit(code)
