"""One-line errors in LeRobot's scripts.

lerobot-train and the other scripts let an exception end the process with its traceback. A HodorError is a
problem the user can fix, and its message names the fix in one line, so it is printed alone, as the `hodor` CLI
prints it; HODOR_DEBUG=1 shows the traceback as well.
"""

from __future__ import annotations

import os
import sys

from hodor_schemas import HodorError


def install_error_hook() -> None:
    """Print an uncaught HodorError as `error: MESSAGE`; every other exception as before."""
    previous = sys.excepthook

    def hook(kind, exc, tb) -> None:
        if issubclass(kind, HodorError) and not os.environ.get("HODOR_DEBUG"):
            print(f"error: {exc}", file=sys.stderr)
        else:
            previous(kind, exc, tb)

    sys.excepthook = hook
