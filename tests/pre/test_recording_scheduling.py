"""Recording leaves the process, and the processes it starts, under the scheduling policy they had.

lerobot's AV1 encoder (SVT-AV1) switches the calling thread to SCHED_FIFO when it runs as root, which is how
CI runs this suite: there, without `lerobot_io.save_episode`, these tests fail.
"""

import os
import subprocess
import sys

from hodor_pre.toy_dataset import ToyDatasetConfig, write_toy_dataset

REAL_TIME = (os.SCHED_FIFO, os.SCHED_RR)


def _policy() -> tuple[int, int]:
    return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority


def _child_policy() -> tuple[int, int]:
    """The policy a process started now inherits."""
    code = "import os; print(os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    policy, priority = map(int, out.split())
    return policy, priority


def test_recording_keeps_the_scheduling_policy(tmp_path):
    before = _policy()
    assert before[0] not in REAL_TIME, "an earlier recording in this process left it real-time"
    write_toy_dataset(tmp_path / "ds", ToyDatasetConfig(episode_lengths=(3, 3), image_size=32))
    assert _policy() == before
    assert _child_policy() == before
