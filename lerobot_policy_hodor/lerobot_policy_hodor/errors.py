"""One-line errors in LeRobot's scripts.

lerobot-train and the other scripts let an exception end the process with its traceback. A HodorError is a
problem the user can fix, and its message names the fix in one line, so it is printed alone, as the `hodor` CLI
prints it, with the settings it names written as LeRobot's options (`--policy.image_size`); HODOR_DEBUG=1 shows
the traceback as well.
"""

from __future__ import annotations

import os
import sys

from hodor_schemas import HodorError
from hodor_schemas.errors import name_settings

FLAGS: dict[str, str] = {}
"""Setting name -> LeRobot's option for it, from every plugin that installed the hook."""
_installed = False


def install_error_hook(prefix: str, fields: list[str]) -> None:
    """Print an uncaught HodorError as `error: MESSAGE`, each of `fields` it names written `--PREFIX.FIELD`; every
    other exception as before. Each plugin calls it with its own config's fields; the hook is installed once."""
    global _installed
    FLAGS.update({name: f"--{prefix}.{name}" for name in fields})
    if _installed:
        return
    _installed = True
    previous = sys.excepthook

    def hook(kind, exc, tb) -> None:
        if issubclass(kind, HodorError) and not os.environ.get("HODOR_DEBUG"):
            print(f"error: {name_settings(str(exc), FLAGS)}", file=sys.stderr)
        else:
            previous(kind, exc, tb)

    sys.excepthook = hook
