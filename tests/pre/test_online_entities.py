"""The online encoder reuses the entities precompute named per task, and names them only for a new task."""

import numpy as np
import pytest

from hodor_pre.precompute_config import resolve_config
from hodor_pre.online import OnlineEncoder
from hodor_testing.toy_dataset import ToyDatasetConfig, write_toy_dataset
from hodor_schemas import EncoderRecord, HodorError, open_cache

TASKS = ToyDatasetConfig().tasks


def test_precompute_records_each_tasks_entities(tmp_path, cli):
    ds = write_toy_dataset(tmp_path / "ds", ToyDatasetConfig(episode_lengths=(3, 3), image_size=32))
    code, _, err = cli("precompute", "--dataset", ds, "--out", tmp_path / "c.zarr", "--preset", "tiny-random", "--cameras",
                       "observation.images.wrist")
    assert code == 0, err
    record = EncoderRecord.from_dict(dict(open_cache(tmp_path / "c.zarr").attrs))
    assert record.entities == ("red block", "blue bowl", "green block")
    assert record.task_entities == {TASKS[0]: ("red block", "blue bowl"), TASKS[1]: ("green block", "blue bowl")}


def _record(entity_model: str | None) -> EncoderRecord:
    config = resolve_config("tiny-random", {"entity_model": entity_model}).to_dict()
    return EncoderRecord(
        config=config, models={}, entities=("red block", "blue bowl", "green block"), cameras=("observation.images.wrist",),
        max_parts=2, mask_size=(8, 8), feature_dims={}, objects_mode="task",
        task_entities={TASKS[0]: ("red block", "blue bowl"), TASKS[1]: ("green block", "blue bowl")},
    )


def test_known_tasks_need_no_extractor_and_a_new_one_asks_it(tmp_path):
    # An LLM that cannot load: a dataset task must not need it, a new task must ask for it.
    encoder = OnlineEncoder(_record(str(tmp_path / "no-such-llm")))
    np.testing.assert_array_equal(encoder.active_for(TASKS[0]), [True, True, False])
    np.testing.assert_array_equal(encoder.active_for(TASKS[1]), [False, True, True])
    with pytest.raises(HodorError, match="cannot load entity model tokenizer '.*no-such-llm'.*: pass a local directory"):
        encoder.active_for("stack the blue bowl on the red block")


def test_a_new_task_is_named_by_the_caches_extractor():
    encoder = OnlineEncoder(_record(None))  # the built-in rules
    np.testing.assert_array_equal(encoder.active_for("put the green block on the red block"), [True, False, True])
