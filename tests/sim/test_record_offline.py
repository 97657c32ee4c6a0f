"""Recording kitchen demonstrations as a LeRobot dataset, and the offline preset's simulator masks."""

import dataclasses
import json
import os

import numpy as np
import pytest

from hodor_cli.app import HODOR_ERROR_EXIT
from hodor_schemas import open_cache
from hodor_sim.experts import EXPERTS

TASK = "light switch"  # the shortest expert episodes (about 41 steps)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, cli):
    out = tmp_path_factory.mktemp("rec") / "ds"
    code, stdout, err = cli("sim", "record", "--task", TASK, "--episodes", "2", "--seed", "3", "--out", out, "--image-size", "96")
    assert code == 0, err
    return out, stdout


def test_recording_opens_as_a_lerobot_dataset(recorded):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out, stdout = recorded
    assert "kept 2 of" in stdout
    ds = LeRobotDataset("hodor/rec", root=out)
    assert ds.num_episodes == 2
    item = ds[5]
    assert item["observation.images.scene"].shape == (3, 96, 96)
    assert item["observation.state"].shape == (9,) and item["action"].shape == (9,)
    assert ds.meta.features["sim.state"]["dtype"] == "float64"
    meta = json.loads((out / "meta/hodor_sim.json").read_text())
    assert meta["task"] == TASK and meta["image_size"] == 96 and len(meta["episode_seeds"]) == 2
    assert meta["camera"]["distance"] > 0 and meta["action_noise"] == 0.05
    assert meta["seed"] == 3 and meta["init_noise"] == 0.05 and meta["video_crf"] == 20 and meta["camera"]["type"] == "free"
    assert set(meta) == {
        "env", "task", "task_text", "camera_key", "camera", "image_size", "seed", "init_noise", "action_noise", "layout",
        "layout_range", "video_crf",
        "episode_seeds", "episode_steps", "attempts", "state_spec", "fps", "env_dt", "controller", "action_space", "versions",
    }
    assert meta["action_space"] == "joint" and ds.meta.features["action"]["names"][0] == "dq0"
    assert meta["controller"] == dataclasses.asdict(EXPERTS[TASK].controller_config)  # the gains its labels were made with
    # Only successes are kept: each episode ends on its first successful step.
    success = ds.hf_dataset.with_format("numpy")[:]["next.success"].ravel()
    ends = np.cumsum(ds.meta.episodes["length"]) - 1
    assert success[ends].all() and success.sum() == 2


def test_recording_leaves_the_process_time_shared(recorded):
    # As root (CI), lerobot's AV1 encoder would leave the recording process under SCHED_FIFO.
    assert os.sched_getscheduler(0) not in (os.SCHED_FIFO, os.SCHED_RR)


def test_existing_output_is_refused(recorded, cli):
    out, _ = recorded
    code, _, err = cli("sim", "record", "--task", TASK, "--episodes", "1", "--out", out)
    # The progress bar is already on stderr when the recorder finds the folder; the error is one line after it.
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert code == HODOR_ERROR_EXIT and len(errors) == 1 and "Traceback" not in err, err
    assert "already exists" in err


def test_record_config_holds_the_kitchen_config():
    from hodor_schemas import HodorError
    from hodor_sim.kitchen import KitchenConfig
    from hodor_sim.record import RecordConfig

    cfg = RecordConfig.for_task(TASK, 4, image_size=96)
    assert cfg.kitchen == KitchenConfig(task=TASK, image_size=96, action_noise=0.05) and cfg.max_attempts == 17
    assert RecordConfig.for_task(TASK, 1, 3, action_noise=0.1, seed=7).kitchen.action_noise == 0.1
    with pytest.raises(HodorError, match="at least 1"):
        RecordConfig.for_task(TASK, 0)
    with pytest.raises(HodorError, match="default kitchen"):
        RecordConfig(KitchenConfig(task=TASK, render=False), 1)


def test_unknown_task(cli, tmp_path):
    code, _, err = cli("sim", "record", "--task", "oven", "--episodes", "1", "--out", tmp_path / "x")
    assert code == HODOR_ERROR_EXIT and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert "unknown task 'oven'" in err and "microwave" in err


@pytest.mark.slow
def test_recording_is_deterministic(recorded, cli, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out, _ = recorded
    again = tmp_path / "again"
    code, _, err = cli("sim", "record", "--task", TASK, "--episodes", "2", "--seed", "3", "--out", again, "--image-size", "96")
    assert code == 0, err
    a = LeRobotDataset("a", root=out).hf_dataset.with_format("numpy")[:]
    b = LeRobotDataset("b", root=again).hf_dataset.with_format("numpy")[:]
    for key in ("action", "observation.state", "sim.state"):
        np.testing.assert_array_equal(a[key], b[key])


def test_task_text_names_the_simulator_object():
    from hodor_pre.entities import extract_entities
    from hodor_sim.objects import KITCHEN_OBJECTS, TASK_TEXT

    for task, text in TASK_TEXT.items():
        assert extract_entities(text) == [task]
        assert task in KITCHEN_OBJECTS


def test_offline_preset_masks_are_the_simulator_segmentation(recorded, cli, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from hodor_sim.kitchen import CameraConfig, KitchenEnv
    from hodor_sim.objects import KitchenMasks

    out, _ = recorded
    cache = tmp_path / "c.zarr"
    code, stdout, err = cli("precompute", "--dataset", out, "--out", cache, "--preset", "offline", "--input-size", "224", "--mask-size", "96")
    assert code == 0, err
    root = open_cache(cache)
    assert root.attrs["entities"] == [TASK] and root.attrs["for_results"] is True
    assert root.attrs["models"]["backbone"]["sha256"].startswith("b0353104")
    meta = json.loads((out / "meta/hodor_sim.json").read_text())
    env = KitchenEnv(task=TASK, render=False)
    masks = KitchenMasks(env.model, [TASK], CameraConfig.from_dict(meta["camera"]), 96)
    states = LeRobotDataset("r", root=out).hf_dataset.select_columns(["sim.state"]).with_format("numpy", dtype=np.float64)[:]["sim.state"]
    g = root["cameras/observation.images.scene"]
    for t in (0, 20, len(states) - 1):
        objects, parts = masks.render(states[t])
        np.testing.assert_array_equal(g["objects/mask"][t], objects)
        assert g["objects/valid"][t, 0] == objects[0].any()
        stored = g["parts/mask"][t][g["parts/valid"][t]]
        assert all((stored[i] & ~objects[0]).sum() == 0 for i in range(len(stored)))  # parts lie inside the object
    # Slot features are the 416-d MobileNetV2 hypercolumn, the scene feature its 1280-d global average.
    assert g["objects/feature"].shape[-1] == 416 and g["scene/feature"].shape[-1] == 1280


def test_rendered_frames_are_the_online_frames(recorded):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from hodor_sim.experts import make_expert
    from hodor_sim.kitchen import KitchenEnv
    from hodor_sim.objects import KitchenFrames

    env = KitchenEnv(task=TASK, image_size=96)
    frames = KitchenFrames(env.model, env.config.camera, 96)
    obs = env.reset(seed=3)
    expert = make_expert(TASK, env)
    for _ in range(5):
        obs, *_ = env.step(expert.act(obs))
    assert np.array_equal(frames.render(env.sim_state()), obs["image"])
    # The dataset's video frames differ from them by the codec's loss.
    out, _ = recorded
    video = LeRobotDataset("r", root=out)[0]["observation.images.scene"]
    state = LeRobotDataset("r", root=out).hf_dataset.select_columns(["sim.state"]).with_format("numpy", dtype=np.float64)[0:1]["sim.state"][0]
    rendered = frames.render(state).astype(np.float32) / 255
    error = np.abs(video.permute(1, 2, 0).numpy() - rendered).mean()
    assert 0 < error < 0.05


def test_offline_preset_needs_a_recorded_dataset(toy_dataset, cli, tmp_path):
    code, _, err = cli("precompute", "--dataset", toy_dataset, "--out", tmp_path / "c.zarr", "--preset", "offline", "--objects", "microwave")
    assert code == HODOR_ERROR_EXIT and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert "hodor sim record" in err
