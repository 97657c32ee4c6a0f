"""One-line errors in LeRobot's scripts.

lerobot-train and the other scripts let an exception end the process with its traceback. A HodorError is a
problem the user can fix, and its message names the fix in one line, so it is printed alone, as the `hodor` CLI
prints it, with the settings it names written as LeRobot's options (`--policy.image_size`); HODOR_DEBUG=1 shows
the traceback as well.
"""

from __future__ import annotations

import dataclasses
import os
import sys

from hodor_schemas import HodorError
from hodor_schemas.errors import name_settings

FLAGS: dict[str, str] = {}
"""Setting name -> LeRobot's option for it, from every plugin that installed the hook."""
_previous = None
"""The hook `excepthook` replaced, which prints every other exception."""


def excepthook(kind, exc, tb) -> None:
    """Print a HodorError as `error: MESSAGE`, with the settings it names as LeRobot's options (`FLAGS`); every
    other exception (and a HodorError under HODOR_DEBUG=1) as the hook it replaced prints it."""
    if issubclass(kind, HodorError) and not os.environ.get("HODOR_DEBUG"):
        print(f"error: {name_settings(str(exc), FLAGS)}", file=sys.stderr)
    else:
        (_previous or sys.__excepthook__)(kind, exc, tb)


def lerobot_flags(prefix: str, config: type) -> dict[str, str]:
    """Field name -> LeRobot's option for it (`--PREFIX.FIELD`) of every field of the dataclass `config`."""
    return {f.name: f"--{prefix}.{f.name}" for f in dataclasses.fields(config)}


def install_error_hook(prefix: str, config: type) -> None:
    """Make `excepthook` the process's, naming each field of `config` `--PREFIX.FIELD`; each plugin calls it with its
    own config, and the hook is installed once."""
    global _previous
    FLAGS.update(lerobot_flags(prefix, config))
    if sys.excepthook is not excepthook:
        _previous, sys.excepthook = sys.excepthook, excepthook
