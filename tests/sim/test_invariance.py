"""`hodor diagnose invariance`: the same states in ind and an OoD scene, slot by slot."""

import json

from hodor_cli.app import HODOR_ERROR_EXIT


def test_masked_crop_slots_ignore_recolouring_and_the_scene_slot_does_not(cli, tmp_path):
    out = tmp_path / "inv.json"
    code, stdout, err = cli(
        "diagnose", "invariance", "--task", "slide cabinet", "--starts", "1", "--frames", "2", "--scenes", "recolored",
        "--input-size", "64", "--image-size", "96", "--slot-features", "masked-crop", "--device", "cpu", "--out", out,
    )
    assert code == 0, err
    report = json.loads(out.read_text())
    change = report["changes"]["recolored"]
    assert report["frames"] == 2 and report["config"]["slot_features"] == "masked-crop"
    assert change["scene"]["mean"] > 0.05 and change["scene"]["frames"] == 2
    assert change["slide cabinet"]["frames"] == 2 and change["slide cabinet"]["max"] == 0.0
    assert all(c["max"] == 0.0 for slot, c in change.items() if slot.startswith("part") and c["frames"])
    assert "slide cabinet" in stdout and "recolored" in stdout


def test_unknown_scene_is_one_line(cli):
    code, _, err = cli("diagnose", "invariance", "--task", "microwave", "--starts", "1", "--frames", "1", "--scenes", "ind")
    assert code == HODOR_ERROR_EXIT and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert "unknown scene 'ind'" in err
