"""`scripts/demo.py` (what `make demo` runs): the whole loop writes its outputs and summary; it replaces only its own
earlier output, and a stage that fails stops it with one line."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

DEMO = Path(__file__).parent.parent / "scripts" / "demo.py"


def demo(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(DEMO), *args], capture_output=True, text=True, timeout=900)


@pytest.mark.slow
def test_the_demo_runs_the_loop_and_replaces_only_its_own_output(tmp_path):
    out = tmp_path / "demo"
    small = ["--out", str(out), "--demos", "1", "--steps", "2", "--rollouts", "1"]
    result = demo(*small)
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["demonstrations"] == 1 and summary["train_steps"] == 2 and summary["rollouts"] == 1
    assert summary["expert_success_rate"] == 1.0 and 0.0 <= summary["policy_success_rate"] <= 1.0
    assert set(summary["seconds_per_stage"]) == {"record", "precompute", "train", "eval policy", "eval expert", "inspect"}
    for name in ("eval.json", "eval-expert.json", "tree.png", "cache.zarr", "run", "dataset"):
        assert (out / name).exists(), name
    assert "policy 0/1" in result.stdout or "policy 1/1" in result.stdout
    # A rerun replaces the demo's own folder; a stage that fails ends the demo with one line, no traceback.
    result = demo("--out", str(out), "--demos", "0")
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines() == ["error: --episodes must be at least 1",
                                                  "error: the demo stopped: `hodor sim` exited 2 (its message is above)"]
    assert not (out / "summary.json").exists()


def test_the_demo_never_replaces_a_folder_it_did_not_write(tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.txt").write_text("mine")
    result = demo("--out", str(tmp_path / "mine"))
    assert result.returncode == 1
    assert result.stderr.strip() == f"error: {tmp_path / 'mine'} exists and was not written by this demo: pass another --out or remove it"
    assert [p.name for p in (tmp_path / "mine").iterdir()] == ["thesis.txt"]
