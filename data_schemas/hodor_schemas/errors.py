"""The project's errors: what a user can fix, said in one line."""

from __future__ import annotations

import re
from collections.abc import Mapping

SETTING_NAME = re.compile(r"`([a-z][a-z0-9_]*)`")
"""How a message names a setting: its field or parameter name in backticks (`image_size`), which each surface
writes as its own option (`name_settings`)."""


class HodorError(Exception):
    """An input or state the user can fix; the message is one line naming the problem and the fix.

    A setting is named by its field or parameter name in backticks (`image_size`), not by a flag of one command
    line: the same setting is `--image-size` to `hodor` and `--env.image_size` to LeRobot's commands, and each
    of them writes it so (`name_settings`). The CLI prints it without a traceback (unless --debug) and exits
    non-zero.
    """


class CacheError(HodorError):
    """A cache that cannot be used as asked."""


class InterruptedCacheError(CacheError):
    """A cache whose creation was interrupted before its layout was complete: nothing in it is finished, so
    it can be created again from scratch (`open_cache` raises it; callers decide by type, not by message)."""


def name_settings(message: str, flags: Mapping[str, str]) -> str:
    """`message` with each setting it names (`SETTING_NAME`) written as the option `flags` gives it on one surface;
    a name the surface has no option for keeps its backticks."""
    return SETTING_NAME.sub(lambda match: flags.get(match[1], match[0]), message)


def describe(exc: BaseException, limit: int = 150) -> str:
    """`Type: first line of the message` of a library's exception, cut to `limit` characters, for the
    parenthesis of a one-line HodorError message."""
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {lines[0][:limit] if lines else ''}".rstrip(": ")
