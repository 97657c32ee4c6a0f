"""The end-effector action space: a kitchen whose reset ends at the task's ready pose and whose step takes a target
relative to the hand, the expert's labels in it, and the recordings, evaluations and checkpoints that carry it."""

import json

import numpy as np
import pytest

from hodor_schemas import HodorError
from hodor_sim.end_effector import EE_ACTION_DIM, EndEffectorExecutor, EndEffectorKitchen, make_kitchen
from hodor_sim.experts import make_expert
from hodor_sim.experts.base import READY_TOLERANCE, JointCommand
from hodor_sim.kitchen import EE_SITE, KitchenConfig, KitchenEnv

TASK = "bottom burner"  # the task the bench records in this space


def ee_kitchen(**config) -> EndEffectorKitchen:
    return make_kitchen(KitchenConfig(task=TASK, render=False, action_space="ee", **config))


def test_the_reset_ends_at_the_ready_pose_and_a_step_moves_the_hand_by_its_target():
    env = ee_kitchen()
    env.reset(seed=3)
    ready = np.array(env.script.ready)
    assert env.steps == 0 and env.script.phase != "ready"
    assert np.abs(env.data.qpos[:7] - ready).max() < READY_TOLERANCE
    start = env.data.site(EE_SITE).xpos.copy()
    for _ in range(5):  # 2 cm ahead in x, the orientation held, the fingers open
        _, _, _, info = env.step(np.array([0.02, 0, 0, 0, 0, 0, 0.03, 0.03], np.float32))
    moved = env.data.site(EE_SITE).xpos - start
    assert moved[0] > 0.02 and np.abs(moved[1:]).max() < 0.005, moved
    assert env.steps == 5 and info["applied_action"].shape == (9,)
    env.close()


def test_a_label_executes_as_the_experts_own_action():
    """The expert's Cartesian command, labelled relative to the hand and executed by a controller with its gains
    and posture, is the joint velocity the expert itself would have taken; a joint-space command is labelled as
    the hand's pose at its joints."""
    env = KitchenEnv(KitchenConfig(task=TASK, render=False))
    env.reset(seed=1)
    expert = make_expert(TASK, env)
    executor = EndEffectorExecutor(env, expert.controller.config, expert.posture)
    here = JointCommand(env.data.qpos[:7].copy(), (0.01, 0.02))
    np.testing.assert_allclose(executor.label(here), [0, 0, 0, 0, 0, 0, 0.01, 0.02], atol=1e-6)
    expert._index = 1  # past `ready`: the script's first Cartesian phase
    command = expert.next_command()
    label = executor.label(command)
    assert label.shape == (EE_ACTION_DIM,) and np.linalg.norm(label[:3]) > 0.05
    own = expert.controller.action(command.position, command.rotation, command.fingers, np.array(expert.posture))
    np.testing.assert_allclose(executor.action(label), own, atol=1e-5)


def test_the_expert_succeeds_through_its_labels_and_a_plain_kitchen_refuses_the_space():
    from hodor_bench.evaluate import ExpertAgent, evaluate

    config = KitchenConfig(task=TASK, render=False, action_space="ee", layout="random", layout_range=0.1)
    result = evaluate(lambda _env: ExpertAgent(), config, episodes=2, seed=5)
    assert result.successes == 2 and all(e.steps < 70 for e in result.per_episode)  # the move to ready is the reset's
    assert result.as_dict()["action_space"] == "ee"
    with pytest.raises(HodorError, match="steps in the joint action space, the config asks for ee: build the kitchen with"):
        KitchenEnv(config)
    with pytest.raises(HodorError, match="unknown action space 'cartesian': choose joint or ee"):
        KitchenConfig(task=TASK, action_space="cartesian")


@pytest.mark.slow
def test_an_end_effector_recording_evaluates_in_its_space(cli, tmp_path):
    """`hodor sim record --action-space ee` stores the 8-d labels and the executor's settings; an evaluation env made
    from the recording steps in that space, and a checkpoint whose actions are another space's is refused by name."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from hodor_bench import agents
    from hodor_schemas import EncoderRecord
    from hodor_sim.experts import EXPERTS
    from hodor_sim.kitchen import ACTION_DIM, STATE_DIM
    from hodor_train.config import PolicyConfig
    from hodor_train.policy import SlotTreePolicy

    out = tmp_path / "ds"
    code, _, err = cli("sim", "record", "--task", TASK, "--episodes", "1", "--seed", "2", "--out", out, "--image-size", "64",
                       "--action-space", "ee")
    assert code == 0, err
    meta = json.loads((out / "meta/hodor_sim.json").read_text())
    assert meta["action_space"] == "ee" and meta["end_effector"] == {"ready": list(EXPERTS[TASK].ready),
                                                                    "posture": list(EXPERTS[TASK].posture)}
    ds = LeRobotDataset("hodor/ee", root=out)
    first = ds[0]
    assert first["action"].shape == (EE_ACTION_DIM,) and ds.meta.features["action"]["names"][:3] == ["dx", "dy", "dz"]
    # The episode starts where the reset's move to ready left the arm.
    assert np.abs(first["observation.state"].numpy()[:7] - np.array(EXPERTS[TASK].ready)).max() < READY_TOLERANCE + 0.02
    assert ds.meta.total_frames == meta["episode_steps"][0] < 70
    assert KitchenConfig.for_recording(meta, TASK).action_space == "ee"

    record = EncoderRecord(config={}, models={}, entities=(), cameras=(), max_parts=0, mask_size=(8, 8), feature_dims={},
                           simulator=meta)
    for width in (EE_ACTION_DIM, ACTION_DIM):
        policy = SlotTreePolicy(PolicyConfig(cameras=(), num_objects=0, action_dim=width, state_dim=STATE_DIM, width=32, heads=2))
        policy.save_pretrained(tmp_path / f"ckpt{width}", {"encoder": record.to_dict()})
    with pytest.raises(HodorError, match="acts in 9 dimensions, its recording's ee action space takes 8"):
        agents.load_policy(tmp_path / f"ckpt{ACTION_DIM}")
    code, _, err = cli("eval", "--checkpoint", tmp_path / f"ckpt{EE_ACTION_DIM}", "--task", TASK, "--episodes", "1", "--max-steps", "3",
                       "--out", tmp_path / "eval.json")
    assert code == 0, err
    assert json.loads((tmp_path / "eval.json").read_text())["per_episode"][0]["steps"] == 3


def test_a_recording_made_before_action_spaces_evaluates_in_joint_velocities():
    made_before = KitchenConfig(task=TASK, image_size=64).as_dict()
    del made_before["action_space"]
    assert KitchenConfig.for_recording(made_before, TASK).action_space == "joint"
    assert KitchenConfig.for_recording({**made_before, "action_space": "ee"}, TASK).action_space == "ee"


def test_hodor_eval_runs_the_expert_in_the_space_asked_for(cli, tmp_path):
    code, out, err = cli("eval", "--expert", "--task", TASK, "--action-space", "ee", "--episodes", "2", "--seed", "5",
                         "--out", tmp_path / "e.json")
    assert code == 0, err
    report = json.loads((tmp_path / "e.json").read_text())
    assert report["action_space"] == "ee" and report["successes"] == 2
    code, _, err = cli("eval", "--checkpoint", tmp_path, "--task", TASK, "--action-space", "ee", "--out", tmp_path / "p.json")
    assert code == 2 and err.strip() == "error: a policy acts in its recording's action space: drop --action-space (it is for --expert)"
    assert not (tmp_path / "p.json").exists()
