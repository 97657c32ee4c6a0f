"""Running work that would make itself real-time in a thread that cannot.

lerobot encodes video with SVT-AV1, which, run as root, switches the thread that runs it (and the encoder
threads it starts) to the real-time policy `SCHED_FIFO` at priority 99. Each such thread then runs before
everything else on its core for as long as it has work: on a 2-core machine an encode starves the rest of the
system for its length, and `nice` cannot help. Putting the policy back after the encode is too late.

Linux keeps capabilities per thread: a thread that drops CAP_SYS_NICE (which is what lets root choose a
real-time policy) can no longer make itself, or the threads it starts, real-time, whatever the rest of the
process may do. SVT-AV1 then encodes as it does for any user ("Svt[warn]: Failed to set thread priority").
A process whose RLIMIT_RTPRIO allows real-time priorities without the capability is not covered (it is 0
unless the system's limits raise it).
"""

from __future__ import annotations

import ctypes
import sys
import threading
from typing import Callable, TypeVar

T = TypeVar("T")

CAP_SYS_NICE = 23
_CAPABILITY_VERSION_3 = 0x20080522  # two 32-bit words per set (linux/capability.h)


class _Header(ctypes.Structure):
    _fields_ = [("version", ctypes.c_uint32), ("pid", ctypes.c_int)]


class _Sets(ctypes.Structure):
    _fields_ = [("effective", ctypes.c_uint32), ("permitted", ctypes.c_uint32), ("inheritable", ctypes.c_uint32)]


def drop_realtime_capability() -> None:
    """Remove CAP_SYS_NICE from the calling thread's capability sets (the other threads keep theirs). A no-op
    off Linux and where the thread does not hold it."""
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(None, use_errno=True)
    header, sets = _Header(_CAPABILITY_VERSION_3, 0), (_Sets * 2)()  # pid 0: this thread
    if libc.capget(ctypes.byref(header), sets) != 0:
        raise OSError(ctypes.get_errno(), "capget failed")
    bit = 1 << CAP_SYS_NICE  # in the first word
    if not (sets[0].effective | sets[0].permitted | sets[0].inheritable) & bit:
        return
    sets[0].effective &= ~bit
    sets[0].permitted &= ~bit
    sets[0].inheritable &= ~bit
    if libc.capset(ctypes.byref(header), sets) != 0:
        raise OSError(ctypes.get_errno(), "capset failed")


def run_without_realtime(work: Callable[[], T]) -> T:
    """`work()` run in a new thread without CAP_SYS_NICE, so that neither it nor any thread it starts can be
    real-time; its result is returned and its exception raised here."""
    outcome: dict[str, object] = {}

    def target() -> None:
        try:
            drop_realtime_capability()
            outcome["value"] = work()
        except BaseException as exc:  # noqa: BLE001 (re-raised in the calling thread)
            outcome["error"] = exc

    thread = threading.Thread(target=target, name="hodor-no-realtime")
    thread.start()
    thread.join()
    if "error" in outcome:
        raise outcome["error"]  # type: ignore[misc]
    return outcome["value"]  # type: ignore[return-value]
