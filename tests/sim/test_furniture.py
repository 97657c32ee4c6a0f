"""Kitchen layouts: random furniture offsets per episode, stored with the state and re-rendered exactly."""

import json

import mujoco
import numpy as np
import pytest

from hodor_schemas import HodorError

from hodor_sim.kitchen import EE_SITE, PRIVILEGED_SIZE, TARGET_SITES, KitchenConfig, KitchenEnv
from hodor_sim.furniture import FIXED_FURNITURE_POS, FURNITURE, LAYOUT_SIZE
from hodor_sim.rendering import STATE_SPEC, restore_state

TASK = "light switch"  # the shortest expert episodes
IMAGE = 48


def test_fixed_furniture_position_is_the_models():
    with KitchenEnv(task=TASK, render=False) as env:
        np.testing.assert_array_equal(env.model.body(FURNITURE).pos, FIXED_FURNITURE_POS)


def test_unknown_layout_and_negative_range_are_refused():
    with pytest.raises(HodorError, match="unknown layout 'tilted'"):
        KitchenConfig(layout="tilted")
    with pytest.raises(HodorError, match="`layout_range` -0.1 must be 0 or more"):
        KitchenConfig(layout="random", layout_range=-0.1)


def test_fixed_layout_stores_the_physics_state_alone():
    with KitchenEnv(task=TASK, render=False) as env:
        env.reset(3)
        assert env.sim_state().shape == (mujoco.mj_stateSize(env.model, STATE_SPEC),)


def test_random_offsets_follow_the_seed_within_the_range():
    config = KitchenConfig(task=TASK, render=False, layout="random", layout_range=0.05)
    with KitchenEnv(config) as env, KitchenEnv(task=TASK, render=False) as fixed:
        offsets = []
        for seed in (3, 4, 3):
            env.reset(seed)
            offsets.append(env.offset.copy())
            state = env.sim_state()
            np.testing.assert_array_equal(state[-LAYOUT_SIZE:], env.offset)
        fixed.reset(3)
        # The furniture and the kettle move, the robot does not; the arm's start is the fixed layout's.
        env.reset(3)
        np.testing.assert_allclose(env.data.body("kettle").xpos[:2], fixed.data.body("kettle").xpos[:2] + env.offset)
        np.testing.assert_allclose(env.data.site("light_site").xpos[:2], fixed.data.site("light_site").xpos[:2] + env.offset)
        np.testing.assert_array_equal(env.data.qpos[:9], fixed.data.qpos[:9])
    assert np.array_equal(offsets[0], offsets[2]) and not np.array_equal(offsets[0], offsets[1])
    assert np.abs(offsets).max() <= 0.05


def test_the_privileged_state_is_the_offset_then_the_target_relative_to_the_hand():
    with KitchenEnv(task=TASK, render=False, layout="random") as env:
        env.reset(3)
        first = env.privileged_state()
        assert first.shape == (PRIVILEGED_SIZE,) and first.dtype == np.float32
        np.testing.assert_array_equal(first[:LAYOUT_SIZE], env.offset.astype(np.float32))
        np.testing.assert_allclose(first[LAYOUT_SIZE:], env.data.site("light_site").xpos - env.data.site("end_effector").xpos, atol=1e-6)
        # The switch is out of the hand's reach at the start (tens of cm); as the arm moves, the offset stays and the reach changes.
        assert 0.1 < np.linalg.norm(first[LAYOUT_SIZE:]) < 1.5
        for _ in range(5):
            env.step(np.full(9, 0.5))
        moved = env.privileged_state()
        np.testing.assert_array_equal(moved[:LAYOUT_SIZE], first[:LAYOUT_SIZE])
        assert np.linalg.norm(moved[LAYOUT_SIZE:] - first[LAYOUT_SIZE:]) > 0.01


def test_a_physics_state_alone_restores_the_fixed_layout():
    # Recordings made before layouts existed store the physics state alone: they show the fixed kitchen,
    # also on a model that a random-layout state moved before.
    with KitchenEnv(task=TASK, render=False, layout="random") as env:
        env.reset(3)
        state = env.sim_state()
        data = mujoco.MjData(env.model)
        restore_state(env.model, data, state[:-LAYOUT_SIZE])
        np.testing.assert_array_equal(env.model.body(FURNITURE).pos, FIXED_FURNITURE_POS)
        restore_state(env.model, data, state)
        np.testing.assert_array_equal(env.model.body(FURNITURE).pos[:2], np.add(FIXED_FURNITURE_POS[:2], env.offset))


@pytest.fixture(scope="module")
def random_recording(tmp_path_factory, cli):
    out = tmp_path_factory.mktemp("layout") / "ds"
    code, _, err = cli("sim", "record", "--task", TASK, "--episodes", "2", "--seed", "3", "--out", out,
                       "--image-size", str(IMAGE), "--layout", "random")
    assert code == 0, err
    return out


def test_replayed_random_layout_states_give_the_env_frames_and_moving_masks(random_recording):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from hodor_sim.experts import make_expert
    from hodor_sim.kitchen_replay import KitchenReplay

    meta = KitchenReplay.read_recording(random_recording)
    assert meta["layout"] == "random" and meta["layout_range"] == KitchenConfig.layout_range
    assert KitchenConfig.for_recording(meta, TASK).layout == "random"
    # Without dtype the numpy format hands float64 columns back as float32.
    table = LeRobotDataset("r", root=random_recording).hf_dataset.select_columns(["sim.state", "episode_index"])
    table = table.with_format("numpy", dtype=np.float64)[:]
    stored, episodes = table["sim.state"], table["episode_index"]
    replay = KitchenReplay(meta)
    frames, masks = replay.frames(), replay.masks([TASK])
    # The recording's env, run again from the kept seeds, renders the raw frames the video was encoded from.
    config = KitchenConfig(task=TASK, image_size=IMAGE, seed=3, action_noise=meta["action_noise"], layout="random")
    first_masks = []
    with KitchenEnv(config) as env:
        expert = make_expert(TASK, env)
        for episode, seed in enumerate(meta["episode_seeds"]):
            obs = env.reset(seed)
            expert.reset()
            states = stored[episodes == episode]
            for state in states:
                np.testing.assert_array_equal(state, env.sim_state())
                assert np.array_equal(frames.render(state), obs["image"])
                obs, *_ = env.step(expert.act(obs))
            first_masks.append(masks.render(states[0])[0][0])
            # The mask moves with the layout: the same physics state in the fixed layout masks elsewhere.
            assert not np.array_equal(masks.render(states[0][:-LAYOUT_SIZE])[0][0], first_masks[-1])
    assert first_masks[0].any() and first_masks[1].any()
    assert not np.array_equal(first_masks[0], first_masks[1])
    assert json.loads((random_recording / "meta/hodor_sim.json").read_text())["state_spec"] == "mjSTATE_PHYSICS+layout_offset"


def test_the_oracle_is_trained_on_the_recorded_privileged_state_and_handed_the_kitchens_own(random_recording, cli, tmp_path, monkeypatch):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from hodor_schemas import open_cache
    from hodor_bench.agents import load_policy
    from hodor_bench.evaluate import evaluate
    from hodor_train.policy import SlotTreePolicy

    table = LeRobotDataset("r", root=random_recording).hf_dataset.select_columns(["sim.state", "sim.privileged", "episode_index"])
    table = table.with_format("numpy", dtype=np.float64)[:]
    privileged, episodes = table["sim.privileged"], table["episode_index"]
    offsets, reach = privileged[:, :LAYOUT_SIZE], privileged[:, LAYOUT_SIZE:]
    # The privileged column starts with the offset the stored state ends with, one per episode, different between
    # episodes; the reach to the switch changes along an episode as the hand nears it.
    np.testing.assert_allclose(offsets, table["sim.state"][:, -LAYOUT_SIZE:], atol=1e-7)
    assert len({tuple(offsets[episodes == e][0]) for e in (0, 1)}) == 2
    assert all((offsets[episodes == e] == offsets[episodes == e][0]).all() for e in (0, 1))
    assert all(np.linalg.norm(reach[episodes == e][-1]) < np.linalg.norm(reach[episodes == e][0]) - 0.05 for e in (0, 1))
    # Each frame's reach is that of its own stored state (read before the step, as evaluation hands it), not the
    # next's: within a millimetre (the live sites lag the joints by one of the step's physics substeps), where the
    # hand moves a centimetre or so a step.
    with KitchenEnv(KitchenConfig(task=TASK, render=False)) as env:
        def reach_of(t):
            restore_state(env.model, env.data, table["sim.state"][t])
            return env.data.site(TARGET_SITES[TASK]).xpos - env.data.site(EE_SITE).xpos
        for t in (0, 5, 10, 20):
            own, following = np.linalg.norm(reach[t] - reach_of(t)), np.linalg.norm(reach[t] - reach_of(t + 1))
            assert own < 1e-3 < following, (t, own, following)

    cache, run = tmp_path / "c.zarr", tmp_path / "run"
    code, _, err = cli("precompute", "--dataset", random_recording, "--out", cache, "--preset", "offline", "--input-size", "64", "--mask-size", "16")
    assert code == 0, err
    np.testing.assert_allclose(open_cache(cache)["frames/privileged"][:], privileged, atol=1e-7)
    code, _, err = cli("train", "--cache", cache, "--out", run, "--levels", "none", "--privileged", "--steps", "2", "--val-fraction", "0",
                       "--horizon", "3", "--temporal-ensemble", "--device", "cpu", "--no-progress")
    assert code == 0, err
    loaded = load_policy(run)
    assert loaded.policy.config.privileged_dim == PRIVILEGED_SIZE and loaded.encoder is None
    seen = []
    act = SlotTreePolicy.select_action
    monkeypatch.setattr(SlotTreePolicy, "select_action", lambda self, trees, state, privileged=None, envs=None: seen.append(privileged[0]) or act(self, trees, state, privileged, envs))
    env_cfg = loaded.env_config(TASK)
    evaluate(lambda _env: loaded.agent(), env_cfg, episodes=2, seed=11, max_steps=2)
    starts = []
    with KitchenEnv(env_cfg) as env:
        for seed in (11, 12):
            env.reset(seed)
            starts.append(env.privileged_state())
    # Each step's own: the episode's first from its start, then the same offset with the reach from where the hand went.
    np.testing.assert_array_equal(np.stack(seen[::2]), np.stack(starts))
    np.testing.assert_array_equal(np.stack(seen[1::2])[:, :LAYOUT_SIZE], np.stack(starts)[:, :LAYOUT_SIZE])
    assert not np.array_equal(np.stack(seen[1::2]), np.stack(starts))



def test_every_task_object_stays_inside_the_default_frame_at_the_layouts_corners():
    from hodor_bench.bench import KITCHEN
    from hodor_sim.kitchen import TASKS
    from hodor_sim.objects import KitchenMasks
    from hodor_sim.rendering import CameraConfig, get_state
    from hodor_sim.furniture import with_offset

    size, reach = 224, KITCHEN["layout_range"]
    with KitchenEnv(KitchenConfig(task=TASK, render=False, layout="random", layout_range=reach)) as env:
        env.reset(seed=0)
        physics = get_state(env.model, env.data)
        masks = KitchenMasks(env.model, list(TASKS), CameraConfig(), size)
        for dx in (-reach, reach):
            for dy in (-reach, reach):
                objects, _ = masks.render(with_offset(physics, np.array([dx, dy])))
                for name, mask in zip(TASKS, objects):
                    ys, xs = np.nonzero(mask)
                    margin = min(xs.min(), ys.min(), size - 1 - xs.max(), size - 1 - ys.max())
                    assert margin >= 5, f"{name} at offset ({dx}, {dy}) is {margin} pixels from the frame's edge"
        masks.close()
