"""`hodor diagnose tracker`: tracked masks against the simulator's masks of a recording."""

import json

from hodor_cli.app import HODOR_ERROR_EXIT


def test_report_scores_the_tracker_and_the_copied_first_mask(cli, offline_recording, tmp_path):
    ds, _, _ = offline_recording("light switch")
    out = tmp_path / "tracker.json"
    code, stdout, err = cli(
        "diagnose", "tracker", "--dataset", ds, "--tracker", "propagate", "--objects", "light switch,slide cabinet",
        "--input-size", "96", "--setting", "topk=3", "--device", "cpu", "--out", out,
    )
    assert code == 0, err
    report = json.loads(out.read_text())
    assert report["tracker"] == "propagate" and report["settings"] == {"topk": "3"} and report["episodes"] == [0]
    assert list(report["objects"]) == ["light switch", "slide cabinet"]
    for name, r in report["objects"].items():
        assert 0 <= r["mean_iou"] <= 1 and 0 <= r["lost_fraction"] <= 1 and r["copy_mean_iou"] is not None, name
        (ious,), (valid,) = r["iou"], r["valid"]
        assert len(ious) == len(valid) == r["visible_frames"] + r["hidden_frames"] > 10
        seen = [i for i in ious if i is not None]
        assert abs(r["mean_iou"] - sum(seen) / len(seen)) < 1e-9
        assert abs(r["lost_fraction"] - sum(not v for i, v in zip(ious, valid) if i is not None) / len(seen)) < 1e-9
    # The slide cabinet neither moves nor is passed by the arm in this task: its first mask is every frame's.
    static = report["objects"]["slide cabinet"]
    assert static["copy_iou"][0] == [1.0] * len(static["copy_iou"][0]) and static["copy_mean_iou"] == 1.0
    assert static["mean_iou"] > 0.95 and static["lost_fraction"] == 0.0  # label propagation keeps it, pixel for pixel
    # The switch's lever turns: its first mask is not every frame's.
    assert report["objects"]["light switch"]["copy_mean_iou"] < 1.0
    assert "light switch" in stdout and "copy" in stdout


def test_bad_input_is_one_line(cli, offline_recording, tmp_path):
    ds, _, _ = offline_recording("light switch")
    for args, message in [
        (("--dataset", tmp_path), "is not a kitchen recording"),
        (("--dataset", ds, "--objects", "toaster"), "unknown object 'toaster'"),
        (("--dataset", ds, "--tracker", "xmem"), "unknown tracker 'xmem'"),
        (("--dataset", ds, "--setting", "radius"), "is not NAME=VALUE"),
        (("--dataset", ds, "--setting", "speed=3"), "unknown setting 'speed'"),
    ]:
        code, _, err = cli("diagnose", "tracker", *args)
        assert code == HODOR_ERROR_EXIT and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
        assert message in err, err
