"""`hodor precompute` end to end on a LeRobot dataset written with LeRobotDataset.create: the cache layout,
equality with the dataset, resume after SIGKILL, and every bad input's one-line error."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zarr

from hodor_cli.app import HODOR_ERROR_EXIT
from hodor_testing.toy_dataset import ToyDatasetConfig, write_toy_dataset
from hodor_schemas import open_cache

TOP, WRIST = "observation.images.top", "observation.images.wrist"
ARGS = ["--preset", "tiny-random", "--objects", "red block,blue bowl"]
HODOR = str(Path(sys.executable).with_name("hodor"))


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    cfg = ToyDatasetConfig(episode_lengths=(6, 4, 5), image_size=48)
    return write_toy_dataset(tmp_path_factory.mktemp("small") / "ds", cfg)


@pytest.fixture(scope="module")
def clean_cache(small_dataset, tmp_path_factory, cli):
    out = tmp_path_factory.mktemp("clean") / "cache.zarr"
    code, stdout, stderr = cli("precompute", "--dataset", small_dataset, "--out", out, *ARGS)
    assert code == 0, stderr
    return out


def _arrays(path: Path) -> dict[str, np.ndarray]:
    root = zarr.open_group(str(path), mode="r")
    return {name: arr[...] for name, arr in root.arrays()} | {
        f"{g}/{name}": arr[...] for g, _ in root.groups() for name, arr in _walk(root[g])
    }


def _walk(group, prefix=""):
    for name, arr in group.arrays():
        yield prefix + name, arr
    for name, sub in group.groups():
        yield from _walk(sub, f"{prefix}{name}/")


def test_layout_and_dataset_equality(clean_cache, small_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = open_cache(clean_cache)
    assert root.attrs["cameras"] == [TOP, WRIST]
    assert root.attrs["entities"] == ["red block", "blue bowl"]
    assert root.attrs["for_results"] is False and "not a result" in root.attrs["not_for_results"]
    assert root.attrs["models"]["backbone"]["id"] == "tiny-random"
    ds = LeRobotDataset("local/ds", root=small_dataset)
    hf = ds.hf_dataset.with_format("numpy")[:]
    T = 15
    np.testing.assert_array_equal(root["frames/action"][:], hf["action"])
    np.testing.assert_array_equal(root["frames/state"][:], hf["observation.state"])
    np.testing.assert_array_equal(root["frames/frame_index"][:], hf["frame_index"])
    np.testing.assert_array_equal(root["frames/episode_index"][:], hf["episode_index"])
    assert root["frames/action"].dtype == np.float32 and root["frames/action"].shape == (T, 7)
    assert root["episodes/length"][:].tolist() == [6, 4, 5] and root["episodes/done"][:].all()
    np.testing.assert_allclose(root["stats/action/mean"][:], hf["action"].mean(0), rtol=1e-5, atol=1e-6)
    m = root.attrs["max_parts"]
    for cam in (TOP, WRIST):
        g = root[f"cameras/{cam}"]
        D = g["objects/feature"].shape[-1]
        assert g["scene/feature"].shape[0] == T and g["scene/feature"].dtype == np.float16
        assert g["scene/box"][:].tolist() == [[0, 0, 1, 1]] * T
        assert g["objects/feature"].shape == (T, 2, D) and g["objects/box"].shape == (T, 2, 4)
        assert g["objects/valid"].shape == (T, 2) and g["objects/valid"].dtype == bool
        assert g["parts/feature"].shape == (T, 2 * m, D) and g["parts/parent"].shape == (T, 2 * m)
        valid, parent = g["parts/valid"][:], g["parts/parent"][:]
        assert (parent[~valid] == -1).all()
        slot_owner = np.repeat(np.arange(2), m)[None].repeat(T, 0)
        assert (parent[valid] == slot_owner[valid]).all()  # object i's parts sit in its own M slots
        boxes = g["objects/box"][:]
        assert ((boxes >= 0) & (boxes <= 1)).all()
        ov = g["objects/valid"][:]
        assert (g["objects/mask"][:].any((2, 3)) == ov).all()  # a valid slot has a mask, an invalid one none
        assert (np.abs(g["objects/feature"][:][~ov]) == 0).all()


def test_inspectable_summary_lines(small_dataset, tmp_path, cli):
    code, out, err = cli("precompute", "--dataset", small_dataset, "--out", tmp_path / "c.zarr", *ARGS, "--episodes", "1", "--cameras", WRIST)
    assert code == 0, err
    assert "1 episodes (4 frames) encoded" in out and "time per stage" in out and "not a result" in out
    root = open_cache(tmp_path / "c.zarr")
    assert root.attrs["cameras"] == [WRIST] and root["episodes/index"][:].tolist() == [1]


def test_rerun_skips_finished_and_keeps_arrays(clean_cache, tmp_path, small_dataset, cli):
    copy = tmp_path / "again.zarr"
    shutil.copytree(clean_cache, copy)
    code, out, _ = cli("precompute", "--dataset", small_dataset, "--out", copy, *ARGS)
    assert code == 0 and "3 already done" in out and "repairing" not in out
    _assert_same_cache(clean_cache, copy)


@pytest.mark.slow
def test_sigkill_then_resume_equals_clean_run(clean_cache, small_dataset, tmp_path):
    out = tmp_path / "killed.zarr"
    cmd = [HODOR, "precompute", "--dataset", str(small_dataset), "--out", str(out), *ARGS]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    deadline = time.time() + 300
    while time.time() < deadline:
        try:
            if zarr.open_group(str(out), mode="r")["episodes/done"][:].sum() >= 1:
                break
        except Exception:
            pass
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = zarr.open_group(str(out), mode="r")["episodes/done"][:]
    assert 1 <= done.sum() < 3, "the kill should land part-way"
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    _assert_same_cache(clean_cache, out)


def _assert_same_cache(clean: Path, resumed: Path) -> None:
    a, b = _arrays(clean), _arrays(resumed)
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(b[name], a[name], err_msg=name)


def test_a_failure_mid_episode_resumes_to_the_clean_cache(clean_cache, small_dataset, tmp_path, cli, monkeypatch):
    from hodor_pre.encoder import SlotTreeEncoder

    encode = SlotTreeEncoder.encode_episode
    calls = []

    def fail_in_the_second_episode(self, frames, *args, progress=None, **kwargs):
        calls.append(len(frames))
        if len(calls) == 3:  # two cameras per episode: the second episode's second camera
            progress(1)
            raise RuntimeError("power cut")
        return encode(self, frames, *args, progress=progress, **kwargs)

    out = tmp_path / "cut.zarr"
    with monkeypatch.context() as patch:
        patch.setattr(SlotTreeEncoder, "encode_episode", fail_in_the_second_episode)
        code, _, _ = cli("precompute", "--dataset", small_dataset, "--out", out, *ARGS)
    assert code != 0 and zarr.open_group(str(out), mode="r")["episodes/done"][:].tolist() == [True, False, False]
    code, stdout, err = cli("precompute", "--dataset", small_dataset, "--out", out, *ARGS)
    assert code == 0 and "1 already done" in stdout, err
    _assert_same_cache(clean_cache, out)


def test_a_failure_while_the_cache_is_created_starts_it_again(clean_cache, small_dataset, tmp_path, cli, monkeypatch):
    from hodor_pre import precompute

    create = precompute.create_cache

    def create_then_fail(*args, **kwargs):
        create(*args, **kwargs)
        raise RuntimeError("disk full")

    out = tmp_path / "new.zarr"
    with monkeypatch.context() as patch:
        patch.setattr(precompute, "create_cache", create_then_fail)
        code, _, _ = cli("precompute", "--dataset", small_dataset, "--out", out, *ARGS)
    assert code != 0 and out.exists() and not zarr.open_group(str(out), mode="r")["episodes/done"][:].any()
    code, stdout, err = cli("precompute", "--dataset", small_dataset, "--out", out, *ARGS)
    assert code == 0 and "0 already done" in stdout, err
    _assert_same_cache(clean_cache, out)


# -- bad input ------------------------------------------------------------------------------------------

def _one_line_error(code, err, *needles):
    lines = [l for l in err.strip().splitlines() if l.startswith("error:")]
    assert code == HODOR_ERROR_EXIT and len(lines) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_missing_path(cli, tmp_path):
    code, _, err = cli("precompute", "--dataset", tmp_path / "nope", "--out", tmp_path / "c.zarr", *ARGS)
    _one_line_error(code, err, "does not exist")
    assert not (tmp_path / "c.zarr").exists()


def test_a_repo_id_is_read_from_lerobots_home_and_cached_beside_it(tmp_path, small_dataset):
    """`--dataset user/name` without --root is the dataset at HF_LEROBOT_HOME/user/name, as lerobot reads it, and
    without --out its cache goes to the dataset's own folder, ROOT/hodor/<preset>.zarr."""
    home = tmp_path / "lerobot-home"
    shutil.copytree(small_dataset, home / "alice" / "blocks")
    env = {**os.environ, "HF_LEROBOT_HOME": str(home), "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    result = subprocess.run([HODOR, "precompute", "--dataset", "alice/blocks", *ARGS], env=env, cwd=tmp_path,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    cache = open_cache(home / "alice" / "blocks" / "hodor" / "tiny-random.zarr")
    assert cache["frames/action"].shape[0] == 6 + 4 + 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lerobot-home"]  # nothing written where it ran


def test_not_a_dataset(cli, tmp_path):
    (tmp_path / "folder").mkdir()
    code, _, err = cli("precompute", "--dataset", tmp_path / "folder", "--out", tmp_path / "c.zarr", *ARGS)
    _one_line_error(code, err, "not a LeRobot dataset", "meta/info.json")


def test_old_format_names_the_converter(cli, tmp_path, small_dataset):
    old = tmp_path / "old"
    shutil.copytree(small_dataset, old)
    info = json.loads((old / "meta/info.json").read_text())
    info["codebase_version"] = "v2.1"
    (old / "meta/info.json").write_text(json.dumps(info))
    code, _, err = cli("precompute", "--dataset", old, "--out", tmp_path / "c.zarr", *ARGS)
    _one_line_error(code, err, "v2.1", "convert_dataset_v21_to_v30")


def test_unknown_camera_lists_cameras(cli, tmp_path, small_dataset):
    code, _, err = cli("precompute", "--dataset", small_dataset, "--out", tmp_path / "c.zarr", *ARGS, "--cameras", "observation.images.side")
    _one_line_error(code, err, "observation.images.side", TOP, WRIST)


def test_truncated_video_names_the_episode(cli, tmp_path, small_dataset):
    broken = tmp_path / "broken"
    shutil.copytree(small_dataset, broken)
    video = next((broken / "videos").rglob("*.mp4"))
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 3])
    out = tmp_path / "c.zarr"
    code, _, err = cli("precompute", "--dataset", broken, "--out", out, *ARGS, "--cameras", TOP)
    _one_line_error(code, err, "episode", TOP)
    assert not out.exists() or not open_cache(out, require_complete=False)["episodes/done"][:].all()


def test_no_task_text_and_no_objects(cli, tmp_path):
    ds = write_toy_dataset(tmp_path / "notask", ToyDatasetConfig(episode_lengths=(3, 2), image_size=32, tasks=(" ",)))
    code, _, err = cli("precompute", "--dataset", ds, "--out", tmp_path / "c.zarr", "--preset", "tiny-random")
    _one_line_error(code, err, "no task text", "--objects")


def test_existing_cache_with_other_settings_is_left_byte_identical(cli, tmp_path, clean_cache, small_dataset):
    copy = tmp_path / "other.zarr"
    shutil.copytree(clean_cache, copy)
    before = {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()}
    code, _, err = cli("precompute", "--dataset", small_dataset, "--out", copy, "--preset", "tiny-random", "--objects", "cup")
    _one_line_error(code, err, "other settings", "--overwrite")
    after = {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()}
    assert before == after


def test_overwrite_replaces_a_cache_and_never_a_folder_of_other_files(cli, tmp_path, clean_cache, small_dataset):
    """--overwrite replaces a cache made with other settings; a folder of the user's own files is refused with it
    as without it, and left as it was."""
    mine = tmp_path / "mine"
    (mine / "sub").mkdir(parents=True)
    (mine / "thesis.txt").write_text("chapter 1")
    (mine / "sub" / "data.csv").write_text("a,b\n1,2\n")
    for flags in ([], ["--overwrite"]):
        code, _, err = cli("precompute", "--dataset", small_dataset, "--out", mine, *ARGS, *flags)
        _one_line_error(code, err, "not a", "--out")
    assert (mine / "thesis.txt").read_text() == "chapter 1" and (mine / "sub" / "data.csv").read_text() == "a,b\n1,2\n"
    other = tmp_path / "other.zarr"
    shutil.copytree(clean_cache, other)
    code, _, err = cli("precompute", "--dataset", small_dataset, "--out", other, "--preset", "tiny-random", "--objects", "cup", "--overwrite")
    assert code == 0, err
    assert open_cache(other).attrs["entities"] == ["cup"]


def test_a_second_writer_of_a_cache_stops_before_touching_it(cli, tmp_path, clean_cache, small_dataset):
    from hodor_schemas import locate
    from hodor_schemas.storage import writer_lock

    copy = tmp_path / "c.zarr"
    shutil.copytree(clean_cache, copy)
    before = {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()}
    with writer_lock(locate(copy)):  # a precompute writing it
        code, _, err = cli("precompute", "--dataset", small_dataset, "--out", copy, *ARGS, "--overwrite")
    _one_line_error(code, err, "another hodor precompute is writing", "--out")
    assert {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()} == before


def test_a_cache_not_yet_packed_is_refused_to_readers_and_finished_by_a_rerun(cli, tmp_path, clean_cache, small_dataset):
    """Every episode encoded but packing not finished (a precompute still at work, or killed while packing):
    training refuses to read it; the same command again finishes it."""
    copy = tmp_path / "c.zarr"
    shutil.copytree(clean_cache, copy)
    zarr.open_group(str(copy), mode="r+").attrs["packed"] = False
    code, _, err = cli("train", "--cache", copy, "--out", tmp_path / "run", "--steps", "1", "--device", "cpu", "--no-progress")
    _one_line_error(code, err, "still being written", "re-run the same command")
    assert not (tmp_path / "run").exists()
    code, out, err = cli("precompute", "--dataset", small_dataset, "--out", copy, *ARGS)
    assert code == 0 and "3 already done" in out, err
    assert open_cache(copy).attrs["packed"] is True


@pytest.mark.parametrize("stage", ["copying", "copied", "copying, an episode undone"])
def test_a_precompute_killed_while_packing_is_finished_by_a_rerun(cli, tmp_path, clean_cache, small_dataset, monkeypatch,
                                                                   stage):
    """Killed while packing its second array, with that array's copy half written (`copying`) or whole beside the
    original (`copied`): the same command again finishes the packing and re-encodes nothing, to the clean cache. A copy
    beside its original is the packing's to finish, not damage of the episodes whose rows it lacks, also where an
    episode is to be encoded again (as a repair that took the copy for damage had left one)."""
    from hodor_schemas import packing

    replace, calls = packing._replace, []

    def killed_at_the_second(array, copy):
        calls.append(array)
        if len(calls) == 2:
            raise KeyboardInterrupt
        replace(array, copy)

    out = tmp_path / "c.zarr"
    with monkeypatch.context() as patch:
        patch.setattr(packing, "_replace", killed_at_the_second)
        code, _, _ = cli("precompute", "--dataset", small_dataset, "--out", out, *ARGS)
    assert code == 130
    copy = calls[1].suffixed(packing.PACKING)
    if stage.startswith("copying"):  # as if killed before the copy was complete
        del zarr.open_array(copy.store(), mode="r+").attrs["complete"]
        chunks = sorted(p for p in copy.fs.find(copy.path) if not p.endswith("zarr.json"))
        copy.fs.rm(chunks[: len(chunks) // 2 + 1])
    undone = stage.endswith("undone")
    if undone:
        zarr.open_group(str(out), mode="r+")["episodes/done"][2] = False
    code, stdout, err = cli("precompute", "--dataset", small_dataset, "--out", out, *ARGS)
    assert code == 0, err
    assert f"{2 if undone else 3} already done" in stdout and "repairing" not in stdout
    assert not [p for p in out.rglob("*") if packing.PACKING in p.name]
    _assert_same_cache(clean_cache, out)


@pytest.mark.parametrize("damage", ["deleted", "truncated"])
def test_a_damaged_chunk_is_refused_by_name_and_repaired_by_a_rerun(cli, tmp_path, clean_cache, small_dataset, damage):
    """A chunk file of object features lost (zarr would read it as zeros) or cut short: training refuses the cache
    naming the array (a lost one; a cut one on reading it), `inspect-cache --verify` names either, and the same
    precompute command re-encodes the episodes whose rows the chunk held, to the clean cache."""
    copy = tmp_path / "c.zarr"
    shutil.copytree(clean_cache, copy)
    array = f"cameras/{TOP}/objects/feature"
    chunk = sorted((copy / array / "c").rglob("*"), key=lambda p: (p.is_dir(), str(p)))[0]
    if damage == "deleted":
        chunk.unlink()
        code, _, err = cli("train", "--cache", copy, "--out", tmp_path / "run", "--steps", "1", "--device", "cpu", "--no-progress")
        _one_line_error(code, err, f"is damaged: {array} has missing chunks (episode 0", "re-run the same hodor precompute command")
        assert not (tmp_path / "run").exists()
    else:
        chunk.write_bytes(chunk.read_bytes()[: chunk.stat().st_size // 2])
    code, _, err = cli("inspect-cache", copy, "--verify")
    _one_line_error(code, err, array, "missing chunks" if damage == "deleted" else "an unreadable chunk")
    code, out, err = cli("precompute", "--dataset", small_dataset, "--out", copy, *ARGS)
    assert code == 0, err
    assert f"repairing: {array} has" in out
    _assert_same_cache(clean_cache, copy)
    code, _, err = cli("inspect-cache", copy, "--verify")
    assert code == 0, err


def test_entity_not_found_is_a_warning_not_a_crash(cli, tmp_path, small_dataset):
    code, out, err = cli(
        "precompute", "--dataset", small_dataset, "--out", tmp_path / "c.zarr", "--preset", "tiny-random",
        "--objects", "red block", "--box-threshold", "1.1", "--episodes", "0", "--cameras", WRIST,
    )
    assert code == 0, err
    assert "warning: 'red block' not found on the first frame of episode 0" in err
    assert not open_cache(tmp_path / "c.zarr")[f"cameras/{WRIST}/objects/valid"][:].any()


def test_objects_all_is_the_untargeted_ablation(cli, tmp_path, small_dataset):
    out = tmp_path / "all.zarr"
    code, _, err = cli("precompute", "--dataset", small_dataset, "--out", out, "--preset", "tiny-random",
                       "--objects", "all", "--max-objects", "3", "--episodes", "0", "--cameras", TOP)
    assert code == 0, err
    root = open_cache(out)
    assert root.attrs["entities"] == ["object 1", "object 2", "object 3"] and root.attrs["objects_mode"] == "all"
    assert "detector" not in root.attrs["models"]  # proposals come from SAM alone
    masks = root[f"cameras/{TOP}/objects/mask"][0]  # first frame: proposals, largest first
    areas = masks.sum((1, 2))
    assert (np.diff(areas[areas > 0]) <= 0).all()


def test_boxes_file_replaces_the_detector(cli, tmp_path, small_dataset):
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps({"*": {"*": {"red block": [0.1, 0.1, 0.5, 0.5]}}}))
    out = tmp_path / "boxes.zarr"
    code, _, err = cli("precompute", "--dataset", small_dataset, "--out", out, *ARGS, "--boxes", boxes, "--episodes", "0", "--cameras", TOP)
    assert code == 0, err
    root = open_cache(out)
    assert "detector" not in root.attrs["models"]
    valid = root[f"cameras/{TOP}/objects/valid"][0]
    assert valid.tolist() == [True, False]  # the bowl has no box: not found, an invalid slot
    assert "'blue bowl' not found on the first frame" in err


def test_bad_boxes_file(cli, tmp_path, small_dataset):
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps({"*": {"*": {"red block": [0.5, 0.1, 0.2, 0.5]}}}))
    code, _, err = cli("precompute", "--dataset", small_dataset, "--out", tmp_path / "c.zarr", *ARGS, "--boxes", boxes)
    _one_line_error(code, err, "red block", "x0 < x1")


def test_redetection_runs_every_k_frames(cli, tmp_path, small_dataset, monkeypatch):
    """--redetect-every 2 on a 4-frame episode: the detector runs on the first frame and again on the third."""
    from hodor_pre.detection import Detector

    calls = []
    detect = Detector.__call__
    monkeypatch.setattr(Detector, "__call__", lambda self, frame, names: calls.append(len(names)) or detect(self, frame, names))
    for every, expected in ((0, 1), (2, 2)):
        calls.clear()
        out = tmp_path / f"r{every}.zarr"
        code, _, err = cli("precompute", "--dataset", small_dataset, "--out", out, *ARGS, "--redetect-every", every, "--episodes", "1",
                           "--cameras", WRIST)
        assert code == 0, err
        assert open_cache(out).attrs["config"]["redetect_every"] == every
        assert len(calls) == expected and set(calls) == {2}, calls  # both entities asked for each time


@pytest.mark.parametrize("episodes", [None, [0, 2]])
def test_decoded_frames_equal_lerobots_items_in_later_episodes(small_dataset, episodes):
    """What precompute encodes is what LeRobotDataset[i] gives, in every episode (rows and video offsets of
    later episodes), for the video and the image camera, with all episodes or a selection."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from hodor_pre import lerobot_io

    src = lerobot_io.open_lerobot("local/ds", small_dataset, episodes, None)
    ds = LeRobotDataset("local/ds", root=small_dataset, video_backend="pyav")
    index = np.asarray(ds.hf_dataset.with_format("numpy")["episode_index"][:])
    for ep in (1, 2) if episodes is None else (2,):
        rows = np.flatnonzero(index == ep)
        timestamps = np.asarray([float(ds[int(i)]["timestamp"]) for i in rows])
        for cam in (TOP, WRIST):
            ours = lerobot_io.decode_frames(src, ep, cam, timestamps)  # (T, H, W, 3) uint8
            theirs = np.stack([(ds[int(i)][cam].permute(1, 2, 0).numpy() * 255).round() for i in rows]).astype(np.uint8)
            assert ours.shape == theirs.shape == (len(rows), 48, 48, 3), cam
            np.testing.assert_array_equal(ours, theirs, err_msg=f"{cam}, episode {ep}")


def test_a_non_finite_state_is_refused_by_episode_and_frame(cli, tmp_path, small_dataset):
    import pyarrow
    import pyarrow.parquet as pq

    broken = tmp_path / "ds"
    shutil.copytree(small_dataset, broken)
    (data,) = sorted(broken.glob("data/*/*.parquet"))
    table = pq.read_table(data).to_pandas()
    row = int(np.flatnonzero((table["episode_index"] == 1) & (table["frame_index"] == 2))[0])
    state = np.stack(table["observation.state"].to_numpy()).copy()
    state[row, 2] = np.nan
    table["observation.state"] = list(state)
    pq.write_table(pyarrow.Table.from_pandas(table, schema=pq.read_schema(data)), data)
    out = tmp_path / "c.zarr"
    code, _, err = cli("precompute", "--dataset", broken, "--out", out, *ARGS)
    assert code == HODOR_ERROR_EXIT and len(err.strip().splitlines()) == 1
    assert "episode 1 frame 2 has a non-finite observation.state" in err and "--episodes" in err
    assert not out.exists()
    # The way out it names works: without that episode the rest is precomputed.
    assert cli("precompute", "--dataset", broken, "--out", out, "--episodes", "0,2", *ARGS)[0] == 0
