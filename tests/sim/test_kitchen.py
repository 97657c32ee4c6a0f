"""KitchenEnv (noise, determinism, observations, state restore) and the scripted experts."""

import mujoco
import numpy as np
import pytest

from hodor_schemas import HodorError

from hodor_sim.experts import make_expert
from hodor_sim.kitchen import (
    ACTION_DIM,
    ARM_DOF,
    STATE_DIM,
    TASKS,
    KitchenConfig,
    KitchenEnv,
    make_renderer,
    restore_state,
)

IMAGE = 64  # small frames keep the rendering tests fast


@pytest.fixture(scope="module")
def env():
    with KitchenEnv(KitchenConfig(task="microwave", render=False)) as kitchen:
        yield kitchen


def rollout(env: KitchenEnv, seed: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Sim states and applied actions of `steps` steps of the env's expert."""
    env.reset(seed)
    expert = make_expert(env.task, env)
    states, actions = [env.sim_state()], []
    for _ in range(steps):
        _, _, _, info = env.step(expert.act())
        states.append(env.sim_state())
        actions.append(info["applied_action"])
    return np.array(states), np.array(actions)


def test_config_rejects_unknown_task():
    with pytest.raises(HodorError, match="slide cabinet"):
        KitchenConfig(task="kettle")


def test_config_defaults():
    config = KitchenConfig(task="hinge cabinet")
    assert config.image_size == 224
    assert config.max_steps > 0
    assert set(config.camera.as_dict()) >= {"distance", "azimuth", "elevation", "lookat"}


def test_reset_is_deterministic_for_a_seed(env):
    first = env.reset(7)["state"]
    state = env.sim_state()
    second = env.reset(7)["state"]
    np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(state, env.sim_state())
    env.reset(8)
    assert not np.array_equal(state, env.sim_state())


def test_init_noise_moves_the_initial_arm_pose():
    poses = {}
    for noise in (0.0, 0.05):
        config = KitchenConfig(task="light switch", render=False, init_noise=noise)
        with KitchenEnv(config) as kitchen:
            kitchen.reset(3)
            poses[noise] = kitchen.data.qpos[:ARM_DOF].copy()
    change = np.abs(poses[0.05] - poses[0.0])
    assert change.max() > 1e-3
    assert change.max() <= 0.05 + 1e-9


def test_observation_shapes_and_types():
    config = KitchenConfig(task="slide cabinet", image_size=IMAGE)
    with KitchenEnv(config) as kitchen:
        obs = kitchen.reset(0)
        assert obs["state"].shape == (STATE_DIM,) and obs["state"].dtype == np.float32
        assert obs["image"].shape == (IMAGE, IMAGE, 3) and obs["image"].dtype == np.uint8
        obs, reward, success, info = kitchen.step(np.zeros(ACTION_DIM, dtype=np.float32))
        assert obs["image"].shape == (IMAGE, IMAGE, 3)
        assert obs["image"].std() > 0  # not a blank frame
        assert reward == 0.0 and not success and info["steps"] == 1
        assert kitchen.sim_state().dtype == np.float64


def test_restore_state_renders_identical_pixels():
    with KitchenEnv(KitchenConfig(task="microwave", image_size=IMAGE)) as kitchen:
        kitchen.reset(2)
        expert = make_expert("microwave", kitchen)
        for _ in range(15):
            obs, *_ = kitchen.step(expert.act())
        state = kitchen.sim_state()
        model = kitchen.model
        data = mujoco.MjData(model)
        restore_state(model, data, state)
        renderer = make_renderer(model, IMAGE)
        renderer.update_scene(data, kitchen.config.camera.to_mjv())
        np.testing.assert_array_equal(renderer.render(), obs["image"])
        renderer.close()


def expert_episode(env: KitchenEnv, expert, seed: int) -> bool:
    """Whether `expert` succeeds from `seed` within the env's step cap; its phase ends stay in `expert.phase_ends`."""
    env.reset(seed)
    expert.reset()
    for _ in range(env.config.max_steps):
        _, _, success, _ = env.step(expert.act())
        if success:
            return True
    return False


def test_success_matches_the_env_goal(env):
    env.reset(0)
    assert not env.success
    env.data.qpos[22] = -0.7  # microwave door near its goal of -0.75
    assert env.success


def test_same_seed_gives_same_expert_trajectory():
    config = KitchenConfig(task="hinge cabinet", render=False, action_noise=0.1)
    with KitchenEnv(config) as kitchen:
        states, actions = rollout(kitchen, seed=4, steps=30)
        again_states, again_actions = rollout(kitchen, seed=4, steps=30)
        other_states, _ = rollout(kitchen, seed=5, steps=30)
    np.testing.assert_array_equal(actions, again_actions)
    np.testing.assert_array_equal(states, again_states)
    assert not np.array_equal(states, other_states)


def test_expert_actions_lie_in_the_action_bounds(env):
    env.reset(1)
    expert = make_expert(env.task, env)
    for _ in range(20):
        action = expert.act()
        assert action.shape == (ACTION_DIM,) and action.dtype == np.float32
        assert np.all(np.abs(action) <= 1.0)
        env.step(action)


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_expert_succeeds(task):
    with KitchenEnv(KitchenConfig(task=task, render=False)) as kitchen:
        expert = make_expert(task, kitchen)
        for seed in (5, 6, 7):
            assert expert_episode(kitchen, expert, seed), f"{task} expert failed on seed {seed}"


def test_rendering_does_not_change_the_trajectory():
    trajectories = []
    for render in (False, True):
        config = KitchenConfig(task="bottom burner", render=render, image_size=IMAGE)
        with KitchenEnv(config) as kitchen:
            trajectories.append(rollout(kitchen, seed=2, steps=10)[0])
    np.testing.assert_array_equal(*trajectories)


def test_closing_one_renderer_leaves_another_intact():
    # MuJoCo's own Renderer.close frees its render context in whichever GL context is current, which
    # destroyed the buffers of other live renderers; evaluation keeps several alive.
    a = KitchenEnv(task="microwave", image_size=48)
    a.reset(seed=0)
    before = a.render()
    b = KitchenEnv(task="microwave", image_size=48)
    b.reset(seed=0)
    b.render()
    b.close()
    assert np.array_equal(a.render(), before)
    a.close()


def test_an_expert_logs_how_each_phase_ends(env):
    """`phase_ends` names each phase left, on its criterion or on its timer, in order, and starts empty each episode."""
    from hodor_sim.experts.base import JointCommand, Phase, ScriptedExpert

    class Script(ScriptedExpert):
        task = "microwave"

        def _phases(self):
            hold = JointCommand(env.data.qpos[:ARM_DOF].copy(), (0.0, 0.0))
            return [Phase("at once", lambda: hold, lambda c: True), Phase("two steps", lambda: hold, max_steps=2),
                    Phase("last", lambda: hold, max_steps=0)]

    env.reset(0)
    script = Script(env)
    phases = []
    for _ in range(4):
        script.next_command()
        phases.append(script.phase)
    assert phases == ["two steps", "two steps", "last", "last"]  # the last phase is never left, whatever its timer
    assert script.phase_ends == [("at once", "criterion"), ("two steps", "timer")]
    script.reset()
    assert script.phase_ends == []


def test_a_swing_door_expert_slides_in_at_its_tolerances():
    """Entry and hook end on the spec's tolerances where the hand comes within them, else on their step limits: the
    recording's noise brings the closed fingers to rest against the hinge cabinet's bar 1-3 cm short of the hook point,
    which its 1 cm misses on these seeds and 2.5 cm catches. No grip phase, as its fingers pull as they entered."""
    from dataclasses import replace

    from hodor_sim.experts.tasks import HingeCabinetExpert

    class Wider(HingeCabinetExpert):
        spec = replace(HingeCabinetExpert.spec, entry_tolerance=0.025, hook_tolerance=0.025)

    config = KitchenConfig(task="hinge cabinet", render=False, layout="random", action_noise=0.05)
    with KitchenEnv(config) as kitchen:
        for expert, ends in ((HingeCabinetExpert(kitchen), "timer"), (Wider(kitchen), "criterion")):
            for seed in (3, 4):
                assert expert_episode(kitchen, expert, seed), f"failed on seed {seed}"
                assert dict(expert.phase_ends)["hook"] == ends, (seed, expert.phase_ends)
                assert "grip" not in dict(expert.phase_ends)


def test_the_burner_turn_runs_ahead_of_the_hand_or_of_the_phase_steps():
    """With `turn_lead` the roll target is the hand's own roll plus the lead, so a hand held still gets the same
    target step after step; the ramp (the default) advances it by `turn_rate` per step of the phase whatever the hand
    does. `roll` reads the hand's roll past the grasp: near 0 as the turn begins."""
    from hodor_sim.experts.controller import rotation_error
    from hodor_sim.experts.tasks import FORWARD, BottomBurnerExpert, gripper_rotation

    class Leading(BottomBurnerExpert):
        turn_lead = 0.3

    config = KitchenConfig(task="bottom burner", render=False)
    with KitchenEnv(config) as kitchen:
        for cls, advances in ((BottomBurnerExpert, True), (Leading, False)):
            kitchen.reset(0)
            expert = cls(kitchen)
            while expert.phase != "turn":
                kitchen.step(expert.act())
            assert abs(expert.roll()) < 0.15
            first, second = expert.next_command(), expert.next_command()  # no step between them: the hand is still
            turned = np.linalg.norm(rotation_error(second.rotation, first.rotation))
            assert (turned > 0.05) == advances, (cls.__name__, turned)
        grasp = gripper_rotation(FORWARD, 0.0, expert.grasp_roll)
        target = rotation_error(first.rotation, grasp)[1]
        assert target == pytest.approx(expert.roll() + 0.3, abs=1e-6)
