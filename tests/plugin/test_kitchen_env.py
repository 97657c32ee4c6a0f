"""The kitchen in lerobot-eval (`--env.type=hodor_kitchen`): for the same checkpoint and seed, lerobot-eval runs
the episodes of `hodor eval` (starts, layout, step cap, success) and reports the same outcomes.

The policy is a state-only one (`hodor train --levels none`) trained a few steps on a synthetic cache that carries
a kitchen recording's `simulator` record (random layout): plumbing only, it turns no knob."""

import json
import sys

import numpy as np
import pytest
import torch
import zarr

from hodor_testing.synthetic_cache import make_synthetic_cache
from hodor_sim.kitchen import ACTION_DIM, STATE_DIM, KitchenConfig

torch.set_num_threads(1)

TASK, SEED, STEPS = "microwave", 3, 6
RECORDING = {**KitchenConfig(task=TASK, image_size=32, layout="random", layout_range=0.1).as_dict(),
             "camera_key": "observation.images.scene", "fps": 12}


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, cli):
    """The last checkpoint of a 4-step state-only `hodor train` run on a cache of RECORDING."""
    folder = tmp_path_factory.mktemp("kitchen")
    cache = make_synthetic_cache(folder / "c.zarr", lengths=(8, 6), cameras=("observation.images.scene",),
                                 action_dim=ACTION_DIM, state_dim=STATE_DIM)
    zarr.open_group(cache, mode="r+").attrs["simulator"] = RECORDING
    code, _, err = cli("train", "--cache", cache, "--out", folder / "run", "--levels", "none", "--steps", "4", "--batch-size", "4",
                       "--width", "32", "--heads", "2", "--hidden", "32", "--val-fraction", "0", "--device", "cpu",
                       "--read-workers", "0", "--no-progress")
    assert code == 0, err
    return folder / "run" / "checkpoints" / "last"


def test_the_env_follows_the_checkpoints_recording(checkpoint):
    from lerobot_env_hodor_kitchen import HodorKitchenEnv

    from hodor_bench.evaluate import step_cap

    env = HodorKitchenEnv(checkpoint=str(checkpoint))
    assert env.task == TASK and env.max_steps == step_cap(TASK) and env.camera == "scene" and env.fps == 12
    assert (env.kitchen.layout, env.kitchen.layout_range, env.kitchen.image_size) == ("random", 0.1, 32)
    assert HodorKitchenEnv(checkpoint=str(checkpoint), layout="fixed", task="light switch").kitchen.layout == "fixed"


def test_an_end_effector_recordings_env_takes_its_actions(tmp_path, cli):
    """A checkpoint trained on an end-effector recording gets a kitchen whose actions are (8,) targets, and whose
    episodes start where the reset's scripted move to the ready pose ends."""
    from lerobot_env_hodor_kitchen import HodorKitchenEnv
    from lerobot_env_hodor_kitchen.gym_env import KitchenGymEnv

    from hodor_sim.end_effector import EE_ACTION_DIM

    cache = make_synthetic_cache(tmp_path / "c.zarr", lengths=(8, 6), cameras=("observation.images.scene",),
                                 action_dim=EE_ACTION_DIM, state_dim=STATE_DIM)
    zarr.open_group(cache, mode="r+").attrs["simulator"] = {**RECORDING, "task": "bottom burner", "action_space": "ee"}
    code, _, err = cli("train", "--cache", cache, "--out", tmp_path / "run", "--levels", "none", "--steps", "2", "--batch-size", "4",
                       "--width", "32", "--heads", "2", "--hidden", "32", "--val-fraction", "0", "--device", "cpu",
                       "--read-workers", "0", "--no-progress")
    assert code == 0, err
    env = HodorKitchenEnv(checkpoint=str(tmp_path / "run" / "checkpoints" / "last"))
    assert env.kitchen.action_space == "ee" and env.features["action"].shape == (EE_ACTION_DIM,)
    gym_env = KitchenGymEnv(**env.gym_kwargs)
    assert gym_env.action_space.shape == (EE_ACTION_DIM,)
    obs, _ = gym_env.reset(seed=SEED)
    assert gym_env.kitchen.steps == 0 and obs["agent_pos"].shape == (STATE_DIM,)
    *_, info = gym_env.step(np.zeros(EE_ACTION_DIM, np.float32))
    assert gym_env.kitchen.steps == 1 and info == {"is_success": False}
    gym_env.close()


@pytest.mark.slow
def test_rollouts_are_hodor_evals(checkpoint):
    """lerobot-eval's rollouts of episodes SEED and SEED + 1 take hodor eval's actions, step by step, from the same
    starts in the same layouts, up to the same step cap."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.envs.factory import make_env
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.scripts.lerobot_eval import rollout
    from lerobot_env_hodor_kitchen import HodorKitchenEnv

    from hodor_bench.agents import load_policy
    from hodor_sim.kitchen import KitchenEnv

    config = HodorKitchenEnv(checkpoint=str(checkpoint), max_steps=STEPS)
    envs = make_env(config, n_envs=1)["hodor_kitchen"][0]
    policy_config = PreTrainedConfig.from_pretrained(checkpoint, cli_overrides=["--device=cpu"])
    policy = get_policy_class("hodor").from_pretrained(checkpoint, config=policy_config)
    pre, post = make_pre_post_processors(policy_config, pretrained_path=str(checkpoint))
    env_pre, env_post = config.get_env_processors()
    loaded = load_policy(checkpoint)  # as hodor eval loads it
    env = KitchenEnv(loaded.env_config(TASK))
    agent = loaded.agent()
    for seed in (SEED, SEED + 1):
        got = rollout(envs, policy, env_pre, env_post, pre, post, seeds=[seed])["action"][0].numpy()  # (T, A)
        obs = env.reset(seed=seed)
        agent.reset(0, obs, env)
        expected = []
        while len(expected) < STEPS:
            expected.append(agent.act([0], [obs], [env])[0])
            obs, *_ = env.step(expected[-1])
        assert got.shape == (STEPS, ACTION_DIM)
        np.testing.assert_allclose(got, np.stack(expected), rtol=1e-5, atol=1e-6, err_msg=f"seed {seed}")
        # The arm's start alone sets a state-only policy's actions: the whole start (furniture offset included).
        kitchen = envs.envs[0].kitchen
        kitchen.reset(seed=seed)
        env.reset(seed=seed)
        assert kitchen.offset.any() and np.array_equal(kitchen.sim_state(), env.sim_state())
    envs.close()
    env.close()


@pytest.fixture(scope="module")
def skilled(skilled_policy):
    """A state-only microwave policy that opens the microwave with the furniture moved by up to 5 cm from some
    starts and not others (conftest.skilled_policy)."""
    return skilled_policy(TASK)


@pytest.mark.slow
def test_lerobot_eval_in_batches_reports_hodor_evals_outcomes(skilled, cli, tmp_path, monkeypatch):
    """lerobot-eval stepping 4 kitchens at once (each with its own action queue) reports, episode by episode,
    the outcomes hodor eval gives one episode at a time from the same starts (furniture moved by up to 5 cm)."""
    from lerobot.scripts import lerobot_eval

    ours = tmp_path / "hodor.json"
    code, _, err = cli("eval", "--checkpoint", skilled, "--task", TASK, "--episodes", "8", "--seed", "0", "--out", ours, "--device", "cpu",
                       "--layout", "random", "--layout-range", "0.05")
    assert code == 0, err
    report = json.loads(ours.read_text())
    outcomes = [e["success"] for e in report["per_episode"]]
    assert 0 < sum(outcomes) < 8, outcomes  # a lerobot-eval reporting all failures (or all successes) would not pass
    monkeypatch.setattr(sys, "argv", [
        "lerobot-eval", f"--policy.path={skilled}", "--env.type=hodor_kitchen", "--eval.n_episodes=8", "--eval.batch_size=4",
        "--env.layout=random", "--env.layout_range=0.05", "--seed=0", "--policy.device=cpu", f"--output_dir={tmp_path / 'lerobot'}",
    ])
    lerobot_eval.main()  # lerobot-eval's entry point: it discovers the installed plugins, as on the command line
    info = json.loads((tmp_path / "lerobot" / "eval_info.json").read_text())
    episodes = info["per_task"][0]["metrics"]
    assert episodes["successes"] == outcomes
    assert info["overall"]["pc_success"] == pytest.approx(100 * report["success_rate"])
    assert info["overall"]["n_episodes"] == 8




def _hub_cache(checkpoint, root, repo_id):
    """`root` laid out as huggingface_hub's cache holding `checkpoint`'s files as hub model `repo_id`."""
    import shutil

    revision = "0" * 40
    repo = root / f"models--{repo_id.replace('/', '--')}"
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(revision)
    shutil.copytree(checkpoint, repo / "snapshots" / revision)


@pytest.mark.slow
def test_lerobot_eval_and_hodor_eval_take_a_hub_model_id(checkpoint, tmp_path):
    """--policy.path=user/repo (no such local folder) is resolved through huggingface_hub's cache, offline here, by
    lerobot-eval with the kitchen env (which reads the recording from it) and by hodor eval alike."""
    import os
    import subprocess

    _hub_cache(checkpoint, tmp_path / "hub", "alice/kitchen-policy")
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HUB_CACHE": str(tmp_path / "hub"), "OMP_NUM_THREADS": "1"}
    bin_dir = os.path.dirname(sys.executable)
    result = subprocess.run([f"{bin_dir}/lerobot-eval", "--policy.path=alice/kitchen-policy", "--env.type=hodor_kitchen",
                             "--eval.n_episodes=1", "--eval.batch_size=1", f"--seed={SEED}", f"--env.max_steps={STEPS}",
                             "--policy.device=cpu", f"--output_dir={tmp_path / 'lerobot'}"], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads((tmp_path / "lerobot" / "eval_info.json").read_text())["overall"]["n_episodes"] == 1
    result = subprocess.run([f"{bin_dir}/hodor", "eval", "--checkpoint", "alice/kitchen-policy", "--task", TASK, "--episodes", "1", "--seed", str(SEED),
                             "--max-steps", str(STEPS), "--out", str(tmp_path / "e.json"), "--device", "cpu"], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads((tmp_path / "e.json").read_text())["per_episode"][0]["steps"] == STEPS
    # A hub id the cache does not hold is one line naming it.
    result = subprocess.run([f"{bin_dir}/hodor", "eval", "--checkpoint", "alice/other", "--task", TASK, "--out", str(tmp_path / "f.json")],
                            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode != 0 and len(result.stderr.strip().splitlines()) == 1 and "alice/other" in result.stderr, result.stderr
