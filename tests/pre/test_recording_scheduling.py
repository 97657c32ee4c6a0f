"""Recording never runs real-time, during the encode or after it.

lerobot's AV1 encoder (SVT-AV1) switches the threads that encode to SCHED_FIFO when it runs as root, which is how
CI runs this suite: there, without `lerobot_io.save_episode`'s encode in a thread that cannot, these tests fail.
"""

import os
import subprocess
import sys
import threading
import time

import pytest

from hodor_pre.scheduling import run_without_realtime
from hodor_testing.toy_dataset import ToyDatasetConfig, write_toy_dataset

REAL_TIME = (os.SCHED_FIFO, os.SCHED_RR)
AS_ROOT = pytest.mark.skipif(os.geteuid() != 0, reason="only root may choose a real-time policy")


def _policy() -> tuple[int, int]:
    return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority


def _child_policy() -> tuple[int, int]:
    """The policy a process started now inherits."""
    code = "import os; print(os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    policy, priority = map(int, out.split())
    return policy, priority


class ThreadPolicies:
    """The scheduling policy of every thread of this process, sampled every 10 ms while in use."""

    def __init__(self) -> None:
        self.seen: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample)

    def _sample(self) -> None:
        while not self._stop.is_set():
            for tid in os.listdir("/proc/self/task"):
                try:
                    self.seen.append(os.sched_getscheduler(int(tid)))
                except OSError:  # the thread ended since the listing
                    pass
            time.sleep(0.01)

    def __enter__(self) -> "ThreadPolicies":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def test_recording_is_never_real_time(tmp_path):
    before = _policy()
    assert before[0] not in REAL_TIME, "an earlier recording in this process left it real-time"
    with ThreadPolicies() as policies:
        write_toy_dataset(tmp_path / "ds", ToyDatasetConfig(episode_lengths=(20, 20), image_size=64))
    assert len(policies.seen) > 20  # sampled through the encodes
    assert not set(policies.seen) & set(REAL_TIME)
    assert _policy() == before
    assert _child_policy() == before


@AS_ROOT
def test_work_run_without_realtime_cannot_become_real_time():
    def make_real_time():
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))

    with pytest.raises(PermissionError):
        run_without_realtime(make_real_time)
    # Only that thread lost the capability: another thread of the process still may (and is put back).
    chosen = []

    def choose_and_restore():
        make_real_time()
        chosen.append(os.sched_getscheduler(0))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))

    worker = threading.Thread(target=choose_and_restore)
    worker.start()
    worker.join()
    assert chosen == [os.SCHED_FIFO]
    assert run_without_realtime(lambda: 42) == 42
