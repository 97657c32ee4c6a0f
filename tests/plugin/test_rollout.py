"""Deployment on a robot: `lerobot-rollout`'s own path (lerobot's parser with --policy.path, build_rollout_context,
the base strategy's control loop and the sync inference engine) drives a lerobot-train checkpoint on a fake robot
that has the toy dataset's cameras and joints, and every control tick sends the robot a finite 7-d action."""

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from threading import Event

import numpy as np
import pytest
import torch

import lerobot_policy_hodor  # noqa: F401  (registers `hodor`, as lerobot's scripts do at start-up)
from lerobot.configs import parser
from lerobot.robots import Robot, RobotConfig
from lerobot.rollout import RolloutConfig, build_rollout_context, create_strategy

torch.set_num_threads(1)

TICKS = 5


@RobotConfig.register_subclass("hodor_fake")
@dataclass(kw_only=True)
class FakeRobotConfig(RobotConfig):
    info: str = ""
    """The dataset's meta/info.json, whose cameras and joints the robot has."""


class FakeRobot(Robot):
    """Random frames and joint positions; records what it is sent and sets `stop` after TICKS actions."""

    config_class = FakeRobotConfig
    name = "hodor_fake"

    def __init__(self, config: FakeRobotConfig, stop: Event):
        super().__init__(config)
        features = json.loads(Path(config.info).read_text())["features"]
        # lerobot's rollout routes only `<joint>.pos` scalars to the policy's state and from its action.
        self.joints = [f"{n}.pos" for n in features["observation.state"]["names"]]
        self.motors = [f"{n}.pos" for n in features["action"]["names"]]
        cameras = [k for k in features if k.startswith("observation.images.")]
        self.cameras = {k.removeprefix("observation.images."): tuple(features[k]["shape"]) for k in cameras}
        self.stop, self.sent = stop, []
        self.rng, self.connected = np.random.default_rng(0), False

    @property
    def observation_features(self) -> dict:
        return {**dict.fromkeys(self.joints, float), **self.cameras}

    @property
    def action_features(self) -> dict:
        return dict.fromkeys(self.motors, float)

    @property
    def is_connected(self) -> bool:
        return self.connected

    def connect(self, calibrate: bool = True) -> None:
        self.connected = True

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def get_observation(self) -> dict:
        frames = {k: self.rng.integers(0, 256, shape, dtype=np.uint8) for k, shape in self.cameras.items()}
        return {**{j: float(v) for j, v in zip(self.joints, self.rng.normal(0, 0.1, len(self.joints)))}, **frames}

    def send_action(self, action: dict) -> dict:
        self.sent.append(action)
        if len(self.sent) == TICKS:
            self.stop.set()
        return action

    def disconnect(self) -> None:
        self.connected = False


@parser.wrap()
def parse(cfg: RolloutConfig) -> RolloutConfig:
    return cfg


@pytest.mark.slow
def test_rollout_drives_a_robot(trained, toy, tmp_path, monkeypatch):
    checkpoint = trained / "checkpoints" / "last" / "pretrained_model"
    args = [
        "--robot.type=hodor_fake", f"--robot.info={toy.dataset / 'meta' / 'info.json'}", f"--robot.calibration_dir={tmp_path}",
        f"--policy.path={checkpoint}", "--strategy.type=base", "--task=pick up the red block and place it in the blue bowl",
        # A tick takes longer than 1/200 s, so the loop never sleeps; and no 3 s glide back to the start pose at teardown.
        "--fps=200", "--return_to_initial_position=false",
    ]
    # RolloutConfig loads --policy.path from sys.argv, as under `lerobot-rollout`.
    monkeypatch.setattr(sys, "argv", ["lerobot-rollout", *args])
    cfg = parse()
    stop = Event()
    robot = FakeRobot(cfg.robot, stop)
    # lerobot's factory looks a third-party robot class up in its config's parent package, which a test module has not.
    monkeypatch.setattr("lerobot.rollout.context.make_robot_from_config", lambda config: robot)
    ctx = build_rollout_context(cfg, stop)
    strategy = create_strategy(cfg.strategy)
    try:
        strategy.setup(ctx)
        strategy.run(ctx)
    finally:
        strategy.teardown(ctx)

    assert not robot.is_connected
    assert len(robot.sent) == TICKS and len(robot.motors) == 7
    for action in robot.sent:
        assert list(action) == robot.motors and np.isfinite(list(action.values())).all()
