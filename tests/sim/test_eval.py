"""Online encoding equals precompute's, and `hodor eval` for the expert and for a trained policy."""

import json
import os

import numpy as np
import pytest

from hodor_cli.app import HODOR_ERROR_EXIT

TASK = "light switch"


def test_online_encoder_gives_the_slots_precompute_wrote(offline_recording, tmp_path):
    """The online encoder, fed a recorded episode frame by frame as evaluation feeds it, gives the slots that
    `hodor precompute`, run in a process of its own, wrote into the cache for that episode."""
    import subprocess
    import sys
    from pathlib import Path

    from hodor_pre import lerobot_io
    from hodor_pre.online import OnlineEncoder
    from hodor_pre.simulators import STATE_KEY, open_replay
    from hodor_schemas import EncoderRecord, open_cache, read_tree

    dataset, _, _ = offline_recording(TASK)
    cache = tmp_path / "c.zarr"
    hodor = Path(sys.executable).with_name("hodor")
    subprocess.run([str(hodor), "precompute", "--dataset", str(dataset), "--out", str(cache), "--preset", "offline", "--input-size", "224",
                    "--mask-size", "48"], check=True, capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    root = open_cache(cache)
    record, cam = EncoderRecord.from_dict(root.attrs), root.attrs["cameras"][0]
    src = lerobot_io.open_lerobot(str(dataset), None, None, None)
    states = lerobot_io.read_column(src, 0, STATE_KEY)[:12]  # (12, state) the episode's first frames
    renderer = open_replay(root.attrs["simulator"]).frames()  # the frames the kitchen shows evaluation
    frames, extras = [renderer.render(s) for s in states], [{STATE_KEY: s} for s in states]
    online = OnlineEncoder(record)
    task = lerobot_io.episode_task(src, 0)
    trees = [online.reset(frames[0], task, extras[0])] + [online.step(f, e) for f, e in zip(frames[1:], extras[1:])]
    written = read_tree(root, cam, slice(0, len(states)), masks=True)
    assert written.object_valid[0].all()
    for t, tree in enumerate(trees):
        got = tree[cam]
        np.testing.assert_array_equal(got.object_valid, written.object_valid[t])
        np.testing.assert_array_equal(got.object_mask, written.object_mask[t])
        np.testing.assert_array_equal(got.part_valid, written.part_valid[t])
        # The cache stores features as float16.
        np.testing.assert_allclose(got.object_feature, written.object_feature[t].astype(np.float32), rtol=2e-3, atol=2e-3)
        np.testing.assert_allclose(got.scene_feature, written.scene_feature[t].astype(np.float32), rtol=2e-3, atol=2e-3)
        np.testing.assert_allclose(got.part_box, written.part_box[t], atol=1e-6)


def test_expert_eval_json(cli, tmp_path):
    out = tmp_path / "e.json"
    code, stdout, err = cli("eval", "--expert", "--env", "kitchen", "--task", TASK, "--episodes", "3", "--seed", "5", "--out", out)
    assert code == 0, err
    report = json.loads(out.read_text())
    assert report["episodes"] == 3 and report["success_rate"] == 1.0 and report["agent"] == "expert"
    assert [e["seed"] for e in report["per_episode"]] == [5, 6, 7]
    assert all(0 < e["steps"] <= report["max_steps"] for e in report["per_episode"])


def _logged_actions(monkeypatch):
    """{episode seed: [action, ...]} of every KitchenEnv stepped from now on."""
    from hodor_sim.kitchen import KitchenEnv

    log, reset, step = {}, KitchenEnv.reset, KitchenEnv.step

    def logged_reset(self, seed=None):
        self._logged = log.setdefault(seed, [])
        return reset(self, seed)

    def logged_step(self, action):
        self._logged.append(np.array(action))
        return step(self, action)

    monkeypatch.setattr(KitchenEnv, "reset", logged_reset)
    monkeypatch.setattr(KitchenEnv, "step", logged_step)
    return log


def test_episodes_in_lockstep_are_the_episodes_run_one_by_one(monkeypatch):
    """Three environments stepped together, each starting the next episode when its own ends, give every
    episode (seed 5 + i) the steps and outcome it gets alone; the report lists them by seed."""
    from hodor_bench.evaluate import ExpertAgent, evaluate
    from hodor_sim.kitchen import KitchenConfig

    config = KitchenConfig(task="microwave", render=False, layout="random", layout_range=0.1)
    alone = evaluate(lambda _env: ExpertAgent(), config, episodes=5, seed=5)
    together = evaluate(lambda _env: ExpertAgent(), config, episodes=5, seed=5, num_envs=3)
    assert together.as_dict()["per_episode"] == alone.as_dict()["per_episode"]
    assert len({e.steps for e in alone.per_episode}) > 1  # episodes of different lengths: the slots go out of step
    assert together.successes == alone.successes == 5


def test_a_policy_acts_in_lockstep_as_alone(offline_recording, tmp_path, cli, monkeypatch):
    """A camera policy's actions in each episode (its own tracks, its own chunks) do not depend on how many
    environments it acts in at once."""
    from hodor_bench.agents import load_policy
    from hodor_bench.evaluate import evaluate

    _, cache, _ = offline_recording(TASK)
    run = tmp_path / "run"
    code, _, err = cli("train", "--cache", cache, "--out", run, "--steps", "3", "--val-fraction", "0", "--no-progress")
    assert code == 0, err
    loaded = load_policy(run)
    assert loaded.policy.config.temporal_ensemble and loaded.encoder is not None
    runs = []
    for num_envs in (1, 2):
        with monkeypatch.context() as patch:
            runs.append(_logged_actions(patch))
            evaluate(lambda _env: loaded.agent(), loaded.env_config(), episodes=3, seed=40, max_steps=4, num_envs=num_envs)
    assert sorted(runs[0]) == sorted(runs[1]) == [40, 41, 42]
    for seed in runs[0]:
        np.testing.assert_allclose(np.stack(runs[1][seed]), np.stack(runs[0][seed]), rtol=1e-4, atol=1e-5, err_msg=f"seed {seed}")
    assert not np.allclose(runs[0][40], runs[0][41])  # the starts differ, and so do the actions


def test_eval_needs_one_agent(cli, tmp_path):
    code, _, err = cli("eval", "--task", TASK, "--out", tmp_path / "e.json")
    assert code == HODOR_ERROR_EXIT and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert "--checkpoint" in err and "--expert" in err


@pytest.mark.slow
def test_policy_eval_end_to_end(tmp_path, cli, offline_recording):
    _, cache, _ = offline_recording(TASK)
    run = tmp_path / "run"
    code, _, err = cli("train", "--cache", cache, "--out", run, "--steps", "20", "--val-fraction", "0", "--no-progress")
    assert code == 0, err
    out = tmp_path / "e.json"
    code, _, err = cli("eval", "--checkpoint", run, "--task", TASK, "--episodes", "2", "--seed", "40", "--out", out,
                       "--max-steps", "6", "--video", tmp_path / "videos")
    assert code == 0, err
    report = json.loads(out.read_text())
    # 6 steps cannot turn the light switch on (its expert needs about 40): every episode runs to the cap.
    assert report["episodes"] == 2 and report["success_rate"] == 0 and report["agent"] == "policy"
    assert [e["steps"] for e in report["per_episode"]] == [6, 6] and [e["seed"] for e in report["per_episode"]] == [40, 41]
    assert report["checkpoint"].endswith("last") and report["trained_task"] == TASK
    assert len(list((tmp_path / "videos").glob("*.mp4"))) == 2


@pytest.mark.slow
def test_chain_runs_policies_in_order(tmp_path, cli, skilled_policy):
    """A light-switch policy that succeeds, then a slide-cabinet policy: each acts in its turn, the second from where
    the first left the scene, until its task is done or its step cap, and an episode ends at its first failure."""
    from hodor_bench.evaluate import step_cap

    tasks = ["light switch", "slide cabinet"]
    out = tmp_path / "chain.json"
    code, _, err = cli("eval", "--chain", "--checkpoint", skilled_policy(tasks[0]), "--checkpoint", skilled_policy(tasks[1]),
                       "--episodes", "3", "--seed", "3", "--out", out)
    assert code == 0, err
    report = json.loads(out.read_text())
    assert report["tasks"] == tasks and len(report["completed"]) == len(report["steps"]) == 3
    assert max(report["completed"]) >= 1, report  # the second policy acted in some episode
    for completed, steps in zip(report["completed"], report["steps"]):
        assert len(steps) == min(completed + 1, len(tasks)), report
        for task, acted in zip(tasks[:completed], steps):  # done, within its cap
            assert 0 < acted <= step_cap(task)
        if completed < len(tasks):  # the one that failed ran to its cap
            assert steps[completed] == step_cap(tasks[completed])


def test_chain_needs_two_checkpoints(cli, tmp_path):
    code, _, err = cli("eval", "--chain", "--checkpoint", tmp_path, "--out", tmp_path / "c.json")
    assert code == HODOR_ERROR_EXIT and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert "two or more" in err


def test_expert_chain_completes_both_tasks(cli, tmp_path):
    # The scripted experts chain: the microwave expert starts wherever the slide-cabinet expert left the arm.
    out = tmp_path / "chain.json"
    code, _, err = cli("eval", "--chain", "--expert", "--task", "slide cabinet", "--task", "microwave",
                       "--episodes", "2", "--seed", "3", "--out", out)
    assert code == 0, err
    report = json.loads(out.read_text())
    assert report["agent"] == "expert" and report["tasks"] == ["slide cabinet", "microwave"]
    assert report["completed"] == [2, 2] and report["reached"] == {"1": 1.0, "2": 1.0}


def test_expert_chain_needs_two_tasks(cli, tmp_path):
    code, _, err = cli("eval", "--chain", "--expert", "--task", "microwave", "--out", tmp_path / "c.json")
    assert code == HODOR_ERROR_EXIT and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert "two or more --task" in err and not (tmp_path / "c.json").exists()


def test_a_state_only_checkpoint_runs_without_frames_or_encoder(tmp_path, monkeypatch):
    from hodor_schemas import EncoderRecord
    from hodor_bench import agents
    from hodor_bench.evaluate import evaluate
    from hodor_sim.kitchen import ACTION_DIM, STATE_DIM, KitchenConfig, KitchenEnv
    from hodor_train.config import PolicyConfig
    from hodor_train.policy import SlotTreePolicy

    record = EncoderRecord(config={}, models={}, entities=(), cameras=(), max_parts=0, mask_size=(8, 8), feature_dims={},
                           simulator=KitchenConfig(task=TASK, image_size=64).as_dict())
    policy = SlotTreePolicy(PolicyConfig(cameras=(), num_objects=0, action_dim=ACTION_DIM, state_dim=STATE_DIM, width=32, heads=2))
    policy.save_pretrained(tmp_path / "ckpt", {"encoder": record.to_dict()})

    def nothing_seen(*args, **kwargs):
        raise AssertionError("a state-only policy needs neither an encoder nor frames")

    with monkeypatch.context() as patch:
        patch.setattr(agents, "OnlineEncoder", nothing_seen)
        patch.setattr(KitchenEnv, "render", nothing_seen)
        loaded = agents.load_policy(tmp_path / "ckpt")
        assert loaded.encoder is None and not loaded.env_config().render
        result = evaluate(lambda _env: loaded.agent(), loaded.env_config(), episodes=2, seed=3, max_steps=4)
    assert [e.steps for e in result.per_episode] == [4, 4]
    # A video still gets its frames.
    evaluate(lambda _env: loaded.agent(), loaded.env_config(), episodes=1, seed=3, max_steps=2, video_dir=tmp_path / "v")
    assert len(list((tmp_path / "v").glob("*.mp4"))) == 1



def test_an_oracle_of_another_privileged_state_is_refused_by_name(tmp_path):
    """An oracle trained on a recording whose privileged column is not the kitchen's (the offset alone, as
    recordings made before the reach was stored) would be handed a state of another width: refused at load."""
    from hodor_bench import agents
    from hodor_schemas import EncoderRecord, HodorError
    from hodor_sim.kitchen import ACTION_DIM, PRIVILEGED_SIZE, STATE_DIM, KitchenConfig
    from hodor_train.config import PolicyConfig
    from hodor_train.policy import SlotTreePolicy

    record = EncoderRecord(config={}, models={}, entities=(), cameras=(), max_parts=0, mask_size=(8, 8), feature_dims={},
                           simulator=KitchenConfig(task=TASK, image_size=64).as_dict())
    for width, refused in ((2, True), (PRIVILEGED_SIZE, False)):
        policy = SlotTreePolicy(PolicyConfig(cameras=(), num_objects=0, action_dim=ACTION_DIM, state_dim=STATE_DIM,
                                             privileged_dim=width, width=32, heads=2))
        policy.save_pretrained(tmp_path / f"ckpt{width}", {"encoder": record.to_dict()})
        if refused:
            with pytest.raises(HodorError, match=f"oracle of a 2-d privileged state, the kitchen's is {PRIVILEGED_SIZE}-d"):
                agents.load_policy(tmp_path / f"ckpt{width}")
        else:
            assert agents.load_policy(tmp_path / f"ckpt{width}").policy.config.privileged_dim == PRIVILEGED_SIZE

@pytest.mark.slow
def test_online_encoder_computes_only_the_slots_the_policy_reads(tmp_path, cli):
    """A policy of the task's object, from a cache of every object: its encoder computes that object's slots
    (here masked crops at --crop-size) and leaves the rest invalid; its actions are those the full encoder gives."""
    from hodor_pre.online import OnlineEncoder
    from hodor_pre.simulators import STATE_KEY
    from hodor_schemas import EncoderRecord, open_cache, spec_from_cache
    from hodor_sim.kitchen import KitchenEnv
    from hodor_train.config import InputsConfig, policy_config_for_cache
    from hodor_train.policy import SlotTreePolicy

    ds, cache = tmp_path / "ds", tmp_path / "c.zarr"
    assert cli("sim", "record", "--task", TASK, "--episodes", "1", "--seed", "7", "--out", ds, "--image-size", "64")[0] == 0
    code, _, err = cli("precompute", "--dataset", ds, "--out", cache, "--preset", "offline", "--objects", "all", "--input-size", "64",
                       "--slot-features", "masked-crop", "--crop-size", "32", "--episodes", "0")
    assert code == 0, err
    attrs = dict(open_cache(cache).attrs)
    record = EncoderRecord.from_dict(attrs)
    assert tuple(record.config["crop_size"]) == (32, 32)
    config = policy_config_for_cache(spec_from_cache(open_cache(cache)), InputsConfig(levels="scene,objects,parts", objects=TASK))
    read = config.object_slots_read(len(record.entities))
    k = record.entities.index(TASK)
    assert read == tuple(i == k for i in range(len(record.entities)))
    assert not any(policy_config_for_cache(spec_from_cache(open_cache(cache)), InputsConfig(levels="scene")).object_slots_read(len(record.entities)))
    policy = SlotTreePolicy(config).eval()

    env = KitchenEnv(task=TASK, image_size=64, camera=record.simulator["camera"])
    obs = env.reset(seed=123)
    extras = {STATE_KEY: env.sim_state()}
    full, lean = OnlineEncoder(record), OnlineEncoder(record, read_objects=read)
    cam = record.cameras[0]
    (got,), (ref,) = lean.reset(obs["image"], "turn on the light switch", extras).values(), full.reset(obs["image"], "turn on the light switch", extras).values()
    m = record.max_parts
    assert ref.object_valid[k] and ref.part_valid[k * m:(k + 1) * m].any()
    # Equal up to batching: the crops go through the backbone in one call, here fewer of them.
    np.testing.assert_allclose(got.object_feature[k], ref.object_feature[k], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(got.part_feature[k * m:(k + 1) * m], ref.part_feature[k * m:(k + 1) * m], rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(got.part_valid[k * m:(k + 1) * m], ref.part_valid[k * m:(k + 1) * m])
    np.testing.assert_array_equal(got.scene_feature, ref.scene_feature)
    others = np.arange(len(record.entities)) != k
    assert not got.object_valid[others].any() and not got.object_feature[others].any()
    assert ref.object_valid[others].any()  # the full encoder did see other objects
    part_others = np.repeat(others, m)
    assert not got.part_valid[part_others].any() and ref.part_valid[part_others].any()
    lean_action = policy.select_action({cam: got}, obs["state"])
    policy.reset()  # the temporal ensemble would average the second call with the first one's chunk
    np.testing.assert_allclose(lean_action, policy.select_action({cam: ref}, obs["state"]), atol=1e-4)
    env.close()


def test_the_encoder_rebuilt_from_the_record_gives_the_arrays_stored_in_the_cache(offline_recording):
    """Replay the recording's stored states through the encoder a checkpoint rebuilds (OnlineEncoder, frame by
    frame) and compare with what precompute wrote: masks, validity, parents and boxes exactly, features to fp16."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from hodor_pre.online import OnlineEncoder
    from hodor_pre.simulators import STATE_KEY
    from hodor_schemas import EncoderRecord, field_path, open_cache
    from hodor_schemas.cache_layout import episode_rows
    from hodor_schemas.slots import SLOT_FIELDS
    from hodor_sim.kitchen_replay import KitchenReplay

    ds, cache, attrs = offline_recording(TASK)
    table = LeRobotDataset("local/recording", root=ds).hf_dataset.with_format("numpy")
    episode = np.asarray(table["episode_index"][:])
    states = np.stack(table[STATE_KEY][:])[episode == 0]  # (T, S), read apart from precompute's reader
    record = EncoderRecord.from_dict(attrs)
    frames = KitchenReplay(record.simulator).frames()
    online = OnlineEncoder(record)
    cam = record.cameras[0]
    trees = [online.reset(frames.render(states[0]), attrs["episode_tasks"][0], {STATE_KEY: states[0]})[cam]]
    trees += [online.step(frames.render(s), {STATE_KEY: s})[cam] for s in states[1:]]
    root = open_cache(cache)
    rows = episode_rows(root, 0)
    assert rows.stop - rows.start == len(states) > 10
    for name in ("object_mask", "object_valid", "object_box", "part_mask", "part_valid", "part_parent", "part_box"):
        stored = root[field_path(cam, name)][rows]
        online_values = np.stack([getattr(t, name) for t in trees]).astype(SLOT_FIELDS[name].dtype)
        np.testing.assert_array_equal(online_values, stored, err_msg=name)
    assert root[field_path(cam, "part_valid")][rows].any() and root[field_path(cam, "object_valid")][rows].all()
    for name in ("scene_feature", "object_feature", "part_feature"):
        stored = root[field_path(cam, name)][rows].astype(np.float32)
        online_values = np.stack([getattr(t, name) for t in trees]).astype(SLOT_FIELDS[name].dtype).astype(np.float32)
        # Precompute batches the backbone over 8 frames, online runs one: the convolutions' batched kernels
        # round differently, so a few values differ by some fp16 steps; a wrong mask or pooling moves them by O(1).
        np.testing.assert_allclose(online_values, stored, rtol=0, atol=0.02, err_msg=name)
        assert np.abs(online_values - stored).mean() < 1e-3 and np.abs(stored).max() > 0.1, name
