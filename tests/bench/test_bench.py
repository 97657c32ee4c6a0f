"""The bench machinery end to end on a tiny profile."""

import json

import pytest


@pytest.mark.slow
def test_tiny_bench_writes_the_report_and_resumes(tmp_path):
    from hodor_sim.bench import REPRESENTATIONS, Profile, run_bench

    profile = Profile("tiny", tasks=("light switch",), demo_counts=(1, 2), seeds=(0,), steps=4, checkpoints=2, rollouts=1,
                      scenes=("ind", "recolored"), input_size=224, workers=2, max_steps=2)
    results = run_bench(profile, tmp_path / "b", echo=lambda *_: None)
    for name in ("results.json", "results.md", "success_vs_demos.png"):
        assert (tmp_path / "b" / name).stat().st_size > 0
    rows = json.loads((tmp_path / "b" / "results.json").read_text())["rows"]
    assert {r["representation"] for r in rows} == set(REPRESENTATIONS)
    assert {r["scene"] for r in rows} == {"ind", "recolored"} and {r["demos"] for r in rows} == {1, 2}
    assert all(r["final"]["trials"] == 1 for r in rows)
    assert {(c["a"], c["b"]) for c in results["comparisons"]} >= {("hodor", "scene-only"), ("hodor", "no-parts")}
    # A rerun finds every piece done and only rewrites the report.
    stamp = {p: p.stat().st_mtime_ns for p in (tmp_path / "b" / "evals").rglob("*.json")}
    run_bench(profile, tmp_path / "b", echo=lambda *_: None)
    assert stamp == {p: p.stat().st_mtime_ns for p in (tmp_path / "b" / "evals").rglob("*.json")}
