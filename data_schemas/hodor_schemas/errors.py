class HodorError(Exception):
    """An input or state the user can fix; the message is one line naming the problem and the fix.

    The CLI prints it without a traceback (unless --debug) and exits non-zero.
    """


class CacheError(HodorError):
    """A cache that cannot be used as asked."""
