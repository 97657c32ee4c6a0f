"""The bench machinery end to end on a tiny profile."""

import json
import shutil

import pytest


@pytest.mark.slow
def test_tiny_bench_writes_the_report_and_resumes(tmp_path, cli, monkeypatch):
    """`hodor bench kitchen` on a tiny profile: the report, its summary lines, and a rerun that redoes nothing."""
    from hodor_bench import bench
    from hodor_bench.bench import Profile, run_bench

    # The task trains 6 steps, not the profile's 4: its checkpoints are steps 3 and 6.
    profile = Profile("tiny", tasks=("light switch",), demo_counts=(1, 2), seeds=(0,), steps=4, task_steps=(("light switch", 6),),
                      checkpoints=2, rollouts=1,
                      scenes=("ind", "recolored"), input_size=224, workers=2, max_steps=2, slot_features="masked-crop",
                      crop_size=64, representations=("hodor", "no-parts", "scene-only", "state-only", "hodor-no-state"))
    monkeypatch.setitem(bench.PROFILES, "tiny", profile)
    code, out, err = cli("bench", "kitchen", "--profile", "tiny", "--out", tmp_path / "b")
    assert code == 0, err
    assert f"wrote {tmp_path / 'b'}/results.json" in out and "final checkpoints, mean over demonstration counts" in out
    results = json.loads((tmp_path / "b" / "results.json").read_text())
    printed = [line for line in out.splitlines() if line.startswith("light switch ")]
    assert len(printed) == len(results["pooled"]) == 2 * len(profile.representations)  # scenes x representations
    from hodor_schemas import open_cache

    attrs = open_cache(tmp_path / "b" / "cache" / "light-switch.zarr").attrs
    # No representation of this profile reads every object, so the cache holds the task's alone.
    assert list(attrs["entities"]) == ["light switch"] and profile.cache_objects is None
    assert attrs["config"]["slot_features"] == "masked-crop" and list(attrs["config"]["crop_size"]) == [64, 64]
    for name in ("results.json", "results.md", "success_vs_demos.png"):
        assert (tmp_path / "b" / name).stat().st_size > 0
    rows = json.loads((tmp_path / "b" / "results.json").read_text())["rows"]
    assert {r["representation"] for r in rows} == set(profile.representations)
    assert {r["scene"] for r in rows} == {"ind", "recolored"} and {r["demos"] for r in rows} == {1, 2}
    assert all(r["final"]["trials"] == 1 for r in rows)
    assert results["profile_settings"]["checkpoint_steps"] == {"light switch": [3, 6]}
    # Each run is evaluated as soon as it has trained, not after every run has: a bench stopped early keeps evals/.
    evals = sorted(p.stat().st_mtime_ns for p in (tmp_path / "b" / "evals").rglob("*.json"))
    trained = sorted(p.stat().st_mtime_ns for p in (tmp_path / "b" / "runs").rglob("last/config.json"))
    assert len(evals) == len(trained) == 10 and evals[0] < trained[-1]
    run = json.loads(next((tmp_path / "b" / "evals").rglob("*.json")).read_text())
    assert set(run["checkpoints"]) == {"3", "6"}
    assert {(c["a"], c["b"]) for c in results["comparisons"]} >= {("hodor", "scene-only"), ("hodor", "no-parts")}
    # A rerun finds every piece done and only rewrites the report.
    stamp = {p: p.stat().st_mtime_ns for p in (tmp_path / "b" / "evals").rglob("*.json")}
    run_bench(profile, tmp_path / "b", echo=lambda *_: None)
    assert stamp == {p: p.stat().st_mtime_ns for p in (tmp_path / "b" / "evals").rglob("*.json")}
    # Its evaluations alone, elsewhere, give the same report without recording or encoding anything again.
    shutil.copytree(tmp_path / "b" / "evals", tmp_path / "c" / "evals")
    again = run_bench(profile, tmp_path / "c", echo=lambda *_: None)
    assert again["rows"] == results["rows"] and sorted(p.name for p in (tmp_path / "c").iterdir()) == [
        "evals", "results.json", "results.md", "success_vs_demos.png", "timings.json"]


def test_each_representation_reads_its_inputs_and_profiles_choose_theirs(tmp_path):
    from hodor_schemas import HodorError, open_cache, spec_from_cache
    from hodor_testing.synthetic_cache import make_synthetic_cache
    from hodor_bench.bench import PROFILES, Profile
    from hodor_bench.representations import REPRESENTATIONS, VISUAL, policy_config

    cache = make_synthetic_cache(tmp_path / "c.zarr", lengths=(3, 2), entities=("light switch", "kettle"), privileged_dim=2)
    spec = spec_from_cache(open_cache(cache))
    for name, rep in REPRESENTATIONS.items():
        cfg = policy_config(name, "light switch", spec)
        assert cfg.state_dim == (spec.state_dim if rep["state"] else 0), name
        assert cfg.privileged_dim == (2 if name == "oracle" else 0), name
        assert (cfg.cameras == ()) == (name in ("state-only", "oracle")), name
        assert name.removesuffix("-no-state") in VISUAL or name in ("state-only", "oracle")
        assert cfg.object_slots == ((0,) if rep["objects"] == "task" and cfg.cameras else ()), name
    # The 2-core profiles bracket HODOR by the blind policy and the oracle; the full one runs every representation.
    for name in ("quick", "standard"):
        assert {"hodor", "state-only", "oracle"} <= set(PROFILES[name].representations), name
    assert PROFILES["full"].representations == tuple(REPRESENTATIONS) and PROFILES["full"].cache_objects == "all"
    assert PROFILES["standard"].cache_objects is None  # each task's own object: no representation reads them all
    assert len(PROFILES["standard"].tasks) >= 3 and "hinge cabinet" in PROFILES["standard"].tasks
    assert max(PROFILES["standard"].demo_counts) <= 100 and len(PROFILES["standard"].demo_counts) >= 2
    assert "slide cabinet" not in PROFILES["quick"].tasks + PROFILES["standard"].tasks
    with pytest.raises(HodorError, match="representations hodr: choose among hodor"):
        Profile("typo", tasks=("light switch",), demo_counts=(1,), seeds=(0,), steps=1, checkpoints=1, rollouts=1,
                scenes=("ind",), input_size=224, workers=1, representations=("hodr",))


def test_a_profile_runs_a_task_at_a_time(cli, tmp_path):
    """`--tasks` narrows the profile to some of its tasks, kept in its order; a task it does not hold is refused
    by name before anything is written."""
    from hodor_bench.bench import PROFILES, Run

    standard = PROFILES["standard"]
    narrowed = standard.only(("bottom burner", "microwave"))
    assert narrowed.tasks == ("microwave", "bottom burner") and narrowed.demo_counts == standard.demo_counts
    assert narrowed.representations == standard.representations and narrowed.steps_of("hinge cabinet") == 20_000
    runs = narrowed.runs()  # tasks, then counts, then seeds, then representations: the report's order
    assert len(runs) == 2 * len(standard.demo_counts) * len(standard.seeds) * len(standard.representations)
    assert (runs[0].task, runs[0].demos, runs[0].seed, runs[1].representation) == ("microwave", 25, 0, "scene-only")
    assert runs[-1] == Run("bottom burner", standard.representations[-1], 100, 1)
    code, _, err = cli("bench", "kitchen", "--profile", "standard", "--tasks", "microwave,kettle", "--out", tmp_path / "b")
    assert code == 2 and err.strip() == ("error: profile standard: tasks kettle: choose among microwave, hinge cabinet, "
                                         "bottom burner"), err
    assert not (tmp_path / "b").exists()


def test_evaluations_from_other_starts_are_refused_by_name(tmp_path):
    """A bench resumed over evaluations made from other starts (seed or count) stops before recording anything:
    the report pairs the representations' rollouts start by start."""
    from hodor_schemas import HodorError
    from hodor_bench.bench import PROFILES, REPORT_SEED, Profile, Run, check_starts, run_bench

    profile = Profile("starts", tasks=("light switch",), demo_counts=(1,), seeds=(0,), steps=1, checkpoints=1, rollouts=2,
                      eval_seed=7, scenes=("ind",), input_size=224, workers=1, representations=("state-only",))
    path = Run("light switch", "state-only", 1, 0).eval_path(tmp_path)
    path.parent.mkdir(parents=True)
    for seed, episodes in ((7, 2), (100_000, 2), (7, 3)):
        path.write_text(json.dumps({"checkpoints": {"1": {"ind": {"seed": seed, "episodes": episodes}}}}))
        if (seed, episodes) == (7, 2):
            check_starts(path, profile)
            continue
        with pytest.raises(HodorError, match=f"evaluated from {episodes} starts from seed {seed} .* asks for 2 from seed 7"):
            run_bench(profile, tmp_path, echo=lambda *_: None)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["evals"]
    # The standard profile reports from starts no setting of the regime was read on.
    assert PROFILES["standard"].eval_seed == REPORT_SEED


def test_a_recording_in_another_action_space_is_refused_by_name(tmp_path):
    """The bottom burner is recorded, trained and evaluated in the end-effector space, the others in joint
    velocities; a bench resumed over a recording made in the other one (or before action spaces: joint velocities)
    stops before encoding it."""
    from hodor_schemas import HodorError
    from hodor_bench.bench import PROFILES, Profile, prepare_task
    from hodor_sim import SIM_META

    assert [PROFILES["standard"].action_space_of(t) for t in PROFILES["standard"].tasks] == ["joint", "joint", "ee"]
    profile = Profile("spaces", tasks=("bottom burner",), demo_counts=(1,), seeds=(0,), steps=1, checkpoints=1, rollouts=1,
                      scenes=("ind",), input_size=224, workers=1, representations=("state-only",))
    meta = tmp_path / "data" / "bottom-burner" / SIM_META
    meta.parent.mkdir(parents=True)
    for recorded in ({}, {"action_space": "joint"}):
        meta.write_text(json.dumps({"layout": "fixed", **recorded}))
        with pytest.raises(HodorError, match="recorded in the joint action space, this bench records bottom burner in ee"):
            prepare_task("bottom burner", profile, tmp_path, echo=lambda *_: None)
    assert not (tmp_path / "cache").exists()
