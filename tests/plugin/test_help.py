"""The LeRobot commands' `--help` with the plugins' types: every option of the policy (and the env) with its doc."""

import subprocess
import sys
from pathlib import Path

import pytest

from hodor_schemas.settings import POLICY, settings
from hodor_train.config import InputsConfig, PolicyConfig, TrainConfig
from lerobot_policy_hodor.configuration_hodor import HodorConfig


@pytest.mark.parametrize("command,extra", [
    ("lerobot-train", []),
    ("lerobot-eval", ["--env.type=hodor_kitchen"]),
    ("lerobot-rollout", []),
])
def test_help_lists_every_policy_option(command, extra):
    # A "%" in a field's doc once broke argparse's help formatter (TypeError), so no user could read the options.
    done = subprocess.run([str(Path(sys.executable).with_name(command)), "--policy.type=hodor", *extra, "--help"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    own = [name for name in HodorConfig.__dataclass_fields__ if name in HodorConfig.__annotations__]
    missing = [name for name in own if f"--policy.{name} " not in done.stdout]
    assert not missing and "--policy.cache" in done.stdout
    # The training settings LeRobot carries under its own names are among its options.
    carried = {s.lerobot for cls in (InputsConfig, PolicyConfig, TrainConfig) for _, _, s in settings(cls) if s.lerobot not in (None, POLICY)}
    if command == "lerobot-train":
        assert {"--steps", "--policy.device", "--dataset.episodes"} <= carried
        assert not [flag for flag in carried if f"{flag} " not in done.stdout]
    assert "The slot-tree cache of the training dataset" in " ".join(done.stdout.split())
    if extra:
        assert "--env.task" in done.stdout
