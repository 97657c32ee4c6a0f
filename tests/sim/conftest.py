"""Kitchen fixtures shared by the simulation tests."""

import pytest


@pytest.fixture(scope="session")
def offline_recording(tmp_path_factory, cli):
    """`get(task)` -> (dataset, cache, cache attributes): one recorded episode (seed 7, 96 px frames) and its
    offline cache (224 px input, 48 px masks), made once per task and session (recording and encoding are
    the slow part of every test that needs a trained kitchen policy)."""
    from hodor_schemas import open_cache

    made = {}

    def get(task: str = "light switch"):
        if task not in made:
            folder = tmp_path_factory.mktemp(task.replace(" ", "-"))
            ds, cache = folder / "ds", folder / "c.zarr"
            code, _, err = cli("sim", "record", "--task", task, "--episodes", "1", "--seed", "7", "--out", ds, "--image-size", "96")
            assert code == 0, err
            code, _, err = cli("precompute", "--dataset", ds, "--out", cache, "--preset", "offline", "--input-size", "224", "--mask-size", "48")
            assert code == 0, err
            made[task] = ds, cache, dict(open_cache(cache).attrs)
        return made[task]

    return get
