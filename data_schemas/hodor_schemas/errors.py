class HodorError(Exception):
    """An input or state the user can fix; the message is one line naming the problem and the fix.

    The CLI prints it without a traceback (unless --debug) and exits non-zero.
    """


class CacheError(HodorError):
    """A cache that cannot be used as asked."""


class InterruptedCacheError(CacheError):
    """A cache whose creation was interrupted before its layout was complete: nothing in it is finished, so
    it can be created again from scratch (`open_cache` raises it; callers decide by type, not by message)."""


def describe(exc: BaseException, limit: int = 150) -> str:
    """`Type: first line of the message` of a library's exception, cut to `limit` characters, for the
    parenthesis of a one-line HodorError message."""
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {lines[0][:limit] if lines else ''}".rstrip(": ")
