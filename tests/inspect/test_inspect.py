"""`hodor inspect-tree` and `hodor inspect-cache` on a cache precomputed from a held-out LeRobot dataset:
the overlay marks the stored masks' pixels on the right frame, the summary's counts are the cache's, and
bad input gets a one-line error."""

import json
import shutil

import cv2
import numpy as np
import pytest
import zarr

from hodor_cli.app import HODOR_ERROR_EXIT
from hodor_pre.viewers.cache_summary import CacheView, false_runs
from hodor_pre.viewers.drawing import ALPHA, BANNER, font, object_colour, part_shade
from hodor_pre.viewers.painting import EpisodeSlots, FramePainter, draw_overlay
from hodor_pre.viewers.tree_figure import FrameSource, write_png
from hodor_pre.viewers.video import write_mp4
from hodor_testing.toy_dataset import ToyDatasetConfig, write_toy_dataset

TOP, WRIST = "observation.images.top", "observation.images.wrist"
RED, BOWL, GREEN = 0, 1, 2  # slot order of the entities named from the toy tasks
# Episode 0 is the red-block task, episode 1 the green-block task. No box is given for the green block, so
# it is involved in episode 1 but never found there: a lost track. The red block is not in episode 1's task.
BOXES = {"*": {"*": {"red block": [0.2, 0.2, 0.45, 0.45], "blue bowl": [0.55, 0.55, 0.85, 0.85]}}}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_toy_dataset(tmp_path_factory.mktemp("held_out") / "ds", ToyDatasetConfig(episode_lengths=(4, 7), image_size=48, seed=3))


@pytest.fixture(scope="module")
def cache(dataset, tmp_path_factory, cli):
    folder = tmp_path_factory.mktemp("cache")
    (folder / "boxes.json").write_text(json.dumps(BOXES))
    out = folder / "c.zarr"
    code, _, stderr = cli("precompute", "--dataset", dataset, "--out", out, "--preset", "tiny-random",
                          "--boxes", folder / "boxes.json", "--points-per-side", "2", "--mask-size", "32")
    assert code == 0, stderr
    return out


def _disc(size, centre, radius):
    ys, xs = np.mgrid[:size, :size]
    return (xs - centre[0]) ** 2 + (ys - centre[1]) ** 2 <= radius ** 2


@pytest.fixture(scope="module")
def known(cache, tmp_path_factory):
    """A copy of the cache with known slots: on episode 1 frame 5 the bowl is a disc whose left half is its
    one part; the red block is lost on frames 1-2 of episode 0."""
    path = tmp_path_factory.mktemp("known") / "c.zarr"
    shutil.copytree(cache, path)
    root = zarr.open_group(str(path), mode="r+")
    row = int(root["episodes/start"][1]) + 5
    m = root.attrs["max_parts"]
    for cam in (TOP, WRIST):
        g = root[f"cameras/{cam}"]
        disc = _disc(32, (19, 14), 8)
        half = disc & (np.arange(32)[None] < 19)
        masks = np.zeros((3, 32, 32), bool)
        masks[BOWL] = disc
        g["objects/mask"][row] = masks
        g["objects/valid"][row] = [False, True, False]
        g["objects/box"][row] = [[0, 0, 0, 0], [11 / 32, 6 / 32, 28 / 32, 23 / 32], [0, 0, 0, 0]]
        parts = np.zeros((3 * m, 32, 32), bool)
        parts[BOWL * m] = half
        g["parts/mask"][row] = parts
        g["parts/valid"][row] = np.arange(3 * m) == BOWL * m
        g["parts/parent"][row] = np.where(np.arange(3 * m) == BOWL * m, BOWL, -1)
        valid = g["objects/valid"][0:4]
        valid[1:3, RED] = False
        g["objects/valid"][0:4] = valid
    return path


def _upscaled(frame, size):
    return cv2.resize(frame, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)


@pytest.mark.parametrize("camera", [TOP, WRIST])
def test_overlay_marks_the_stored_mask_pixels(known, camera):
    view = CacheView(known)
    slots = EpisodeSlots(view, view.position(1), [camera])
    frame = FrameSource(view, slots, None).frames(camera, [5])[0]  # (48, 48, 3)
    painter = FramePainter(view, slots)
    size = painter.size[camera]
    assert size == (384, 384)  # 48-pixel frames drawn 8 times larger
    tree = slots.tree(camera, 5)
    img = draw_overlay(frame, tree, slots.states(camera, 5), view.entities, size).finish()

    base = _upscaled(frame, size).astype(float)
    tinted = np.abs(img - (base * (1 - ALPHA) + np.array(object_colour(BOWL)) * ALPHA)).max(-1) <= 1.5
    mask = cv2.resize(tree.object_mask[BOWL].astype(np.uint8), size[::-1], interpolation=cv2.INTER_NEAREST).astype(bool)
    assert tinted[mask].mean() > 0.85  # the fill covers the stored mask (outlines and the label cover the rest)
    near = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert tinted[~near].mean() < 0.002  # and nothing beyond its edge
    # The part is outlined in its object's first shade, around the left half of the disc.
    part = cv2.resize(tree.part_mask[BOWL * view.max_parts].astype(np.uint8), size[::-1], interpolation=cv2.INTER_NEAREST)
    ring = cv2.dilate(part, np.ones((5, 5), np.uint8)).astype(bool) & ~cv2.erode(part, np.ones((5, 5), np.uint8)).astype(bool)
    shade = (img == np.array(part_shade(object_colour(BOWL), 0))).all(-1)
    assert shade.sum() > 200 and shade[ring].sum() / shade.sum() > 0.95


def test_frames_are_the_requested_ones(cache):
    view = CacheView(cache)
    slots = EpisodeSlots(view, view.position(1), [TOP, WRIST])
    source = FrameSource(view, slots, None)
    for cam in (TOP, WRIST):  # a video camera and an image camera
        every = source.frames(cam, list(range(7)))
        np.testing.assert_array_equal(source.frames(cam, [5])[0], every[5])
        assert not np.array_equal(every[5], every[0])  # the block moves, so a wrong frame would show


def test_slot_states_read_lost_and_not_in_task(known):
    view = CacheView(known)
    slots = EpisodeSlots(view, view.position(1), [TOP])
    states = slots.states(TOP, 5)
    assert [s.label for s in states] == ["not in task", "", "lost"]
    assert states[GREEN].last_seen == -1  # never found in this episode
    lost_red = EpisodeSlots(view, view.position(0), [TOP]).states(TOP, 2)[RED]
    assert lost_red.label == "lost" and lost_red.last_seen == 0


def test_cli_writes_a_readable_png(known, cli, tmp_path):
    out = tmp_path / "tree.png"
    code, stdout, stderr = cli("inspect-tree", "--cache", known, "--episode", 1, "--frame", 5, "--out", out)
    assert code == 0, stderr
    img = cv2.imread(str(out))[..., ::-1]
    assert img.shape[0] >= 200 and img.shape[1] >= 300
    assert (img[:15] == BANNER).all(-1).mean() > 0.5  # the random-weights banner
    assert "wrote" in stdout and "not a result" in stdout
    assert [p.name for p in tmp_path.iterdir()] == ["tree.png"]  # no temporary file left behind
    code, _, _ = cli("inspect-tree", "--cache", known, "--episode", 1, "--frame", 5, "--camera", "wrist", "--out", tmp_path / "one.png")
    one = cv2.imread(str(tmp_path / "one.png"))
    assert code == 0 and one.shape[0] < img.shape[0]  # one camera panel instead of two


def test_cli_sheet_and_video(known, cli, tmp_path):
    code, _, stderr = cli("inspect-tree", "--cache", known, "--episode", 1, "--sheet", "--count", 4,
                          "--out", tmp_path / "sheet.png", "--video", tmp_path / "ep.mp4", "--frames", "2:6", "--fps", 5)
    assert code == 0, stderr
    assert cv2.imread(str(tmp_path / "sheet.png")).shape[1] >= 640
    video = cv2.VideoCapture(str(tmp_path / "ep.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 4 and video.get(cv2.CAP_PROP_FPS) == 5
    ok, first = video.read()
    assert ok and first.shape[0] % 2 == 0 and first.shape[1] % 2 == 0


def test_failed_write_leaves_nothing(known, tmp_path, monkeypatch):
    view = CacheView(known)
    slots = EpisodeSlots(view, view.position(1), [TOP])
    canvas = FramePainter(view, slots).frame(5, {TOP: FrameSource(view, slots, None).frames(TOP, [5])[0]})

    def broken(path, img):
        open(path, "wb").write(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(cv2, "imwrite", broken)
    with pytest.raises(OSError):
        write_png(tmp_path / "tree.png", canvas)
    assert list(tmp_path.iterdir()) == []


def test_write_mp4_pads_to_even_and_leaves_nothing_on_failure(tmp_path):
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (31, 45, 3), np.uint8) for _ in range(3)]
    assert write_mp4(tmp_path / "v.mp4", iter(frames), fps=4) == 3
    video = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    ok, first = video.read()
    assert ok and first.shape == (32, 46, 3) and int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 3

    def failing():
        yield frames[0]
        raise OSError("disk full")

    with pytest.raises(OSError):
        write_mp4(tmp_path / "w.mp4", failing(), fps=4)
    assert [p.name for p in tmp_path.iterdir()] == ["v.mp4"]


def _lost_spans(valid, active, episodes, starts, lengths):
    spans = []
    for pos, (s, n) in enumerate(zip(starts, lengths)):
        if not active[pos]:
            continue
        t = 0
        while t < n:
            if valid[s + t]:
                t += 1
                continue
            a = t
            while t < n and not valid[s + t]:
                t += 1
            spans.append({"episode": int(episodes[pos]), "start": a, "stop": t})
    return spans


@pytest.mark.parametrize("which", ["cache", "known"])
def test_inspect_cache_json_counts_are_the_cache_arrays(which, request, cli):
    path = request.getfixturevalue(which)
    code, stdout, stderr = cli("inspect-cache", path, "--json")
    assert code == 0, stderr
    s = json.loads(stdout)
    root = zarr.open_group(str(path), mode="r")
    starts, lengths = root["episodes/start"][:], root["episodes/length"][:]
    assert s["episodes"]["count"] == 2 and s["episodes"]["index"] == [0, 1] and s["episodes"]["length"] == lengths.tolist() == [4, 7]
    assert s["frames"] == 11 and s["entities"] == ["red block", "blue bowl", "green block"]
    assert s["for_results"] is False and "not a result" in s["note"]
    active = np.array([root.attrs["episode_active"][str(e)] for e in (0, 1)])  # (E, K)
    m = root.attrs["max_parts"]
    for cam in (TOP, WRIST):
        g = root[f"cameras/{cam}"]
        valid, pvalid, parent = g["objects/valid"][:], g["parts/valid"][:], g["parts/parent"][:]
        rows_active = np.repeat(active, lengths, axis=0)  # (T, K)
        for k, name in enumerate(s["entities"]):
            o = s["objects"][cam][name]
            present = rows_active[:, k] & valid[:, k]
            assert o["expected_frames"] == rows_active[:, k].sum()
            assert o["valid_frames"] == present.sum()
            assert o["valid_fraction"] == pytest.approx(present.sum() / rows_active[:, k].sum())
            parts = ((pvalid & (parent == k)).sum(1))[present]
            assert o["parts_per_frame"] == (pytest.approx(parts.mean()) if present.any() else None)
            assert o["parts_max"] == (parts.max() if present.any() else 0) <= m
            assert o["lost_spans"] == _lost_spans(valid[:, k], active[:, k], root["episodes/index"][:], starts, lengths)
        # The green block has no box: lost on every frame of the one episode that involves it.
        assert s["objects"][cam]["green block"]["lost_spans"] == [{"episode": 1, "start": 0, "stop": 7}]
        if which == "known":
            assert {"episode": 0, "start": 1, "stop": 3} in s["objects"][cam]["red block"]["lost_spans"]


def test_inspect_cache_text(known, cli):
    code, stdout, _ = cli("inspect-cache", known)
    assert code == 0
    assert "random weights: not a result" in stdout
    assert "ep 1 0:7" in stdout and "ep 0 1:3" in stdout
    assert "box_threshold" in stdout and "tiny-random" in stdout


def test_false_runs():
    assert false_runs(np.array([True, False, False, True, False])) == [(1, 3), (4, 5)]
    assert false_runs(np.array([True, True])) == []


def _one_line_error(cli, *args):
    code, stdout, stderr = cli(*args)
    lines = stderr.strip().splitlines()
    assert code == HODOR_ERROR_EXIT and len(lines) == 1 and lines[0].startswith("error:"), stderr
    return lines[0]


def test_errors(known, cli, tmp_path):
    png = tmp_path / "x.png"
    base = ("inspect-tree", "--cache", known, "--out", png)
    assert "holds dataset episodes 0-1" in _one_line_error(cli, *base, "--episode", 2, "--frame", 0)
    assert "episode 1 has 7 frames (0-6)" in _one_line_error(cli, *base, "--episode", 1, "--frame", 7)
    assert "--dataset" in _one_line_error(cli, *base, "--episode", 1, "--frame", 0, "--dataset", tmp_path / "nowhere")
    assert "cameras" in _one_line_error(cli, *base, "--episode", 1, "--frame", 0, "--camera", "side")
    assert "--frames" in _one_line_error(cli, *base, "--episode", 1, "--sheet", "--frames", "3:99")
    assert "--frame F" in _one_line_error(cli, *base, "--episode", 1)
    assert "does not exist" in _one_line_error(cli, "inspect-cache", tmp_path / "none.zarr")
    assert "--fps 0 must be positive" in _one_line_error(cli, "inspect-tree", "--cache", known, "--episode", 1, "--video", tmp_path / "x.mp4", "--fps", 0)
    (tmp_path / "file").write_text("")
    assert "a file stands where" in _one_line_error(cli, *base[:-1], tmp_path / "file" / "x.png", "--episode", 1, "--frame", 0)
    assert not png.exists()


def test_moved_dataset(known, dataset, cli, tmp_path):
    moved = tmp_path / "c.zarr"
    shutil.copytree(known, moved)
    root = zarr.open_group(str(moved), mode="r+")
    root.attrs["dataset"] = {**root.attrs["dataset"], "root": str(tmp_path / "gone")}
    assert "pass --dataset DIR" in _one_line_error(cli, "inspect-tree", "--cache", moved, "--episode", 1, "--frame", 0, "--out", tmp_path / "x.png")
    code, _, stderr = cli("inspect-tree", "--cache", moved, "--episode", 1, "--frame", 0, "--out", tmp_path / "x.png", "--dataset", dataset)
    assert code == 0, stderr


def test_help_says_which_index(cli):
    code, stdout, _ = cli("inspect-tree", "--help")
    text = " ".join(stdout.replace("│", " ").split())  # however the help was wrapped
    assert code == 0 and "Dataset episode index" in text and "Frame index within the episode" in text


def test_labels_are_at_least_12_pixels_high():
    left, top, right, bottom = font().getbbox("H")
    assert bottom - top >= 12
