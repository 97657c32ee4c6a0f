"""Precision is a setting of the cache, applied on any device; the device is not part of a cache's identity."""

import numpy as np
import pytest

from hodor_pre.backbone import load_backbone
from hodor_pre.precompute_config import PrecomputeConfig, resolve_config
from hodor_pre.pipeline import EntityPlan, Pipeline
from hodor_schemas import HodorError


def test_bfloat16_is_applied_on_the_cpu_too():
    frames = np.random.default_rng(0).integers(0, 256, (2, 56, 56, 3), dtype=np.uint8)
    full = load_backbone("tiny-random", "cpu", (56, 56), seed=0)(frames)
    half = load_backbone("tiny-random", "cpu", (56, 56), seed=0, precision="bfloat16")(frames)
    assert full.patches.dtype == half.patches.dtype  # features leave the backbone as float32 either way
    diff = (full.patches - half.patches).abs().max() / full.patches.abs().max()
    assert 0 < diff < 0.1  # bfloat16 rounding: another number, close to the float32 one


def test_the_recorded_precision_reaches_the_rebuilt_models():
    recorded = resolve_config("tiny-random", {"precision": "bfloat16"}).to_dict()  # as a cache records it
    pipeline = Pipeline(PrecomputeConfig.from_dict(recorded), EntityPlan(["red block"], {}))  # as OnlineEncoder builds it
    assert pipeline.backbone.precision == "bfloat16" and pipeline.source.segmenter.precision == "bfloat16"


def test_device_is_not_part_of_the_identity_and_precision_is():
    assert PrecomputeConfig(device="cuda").identity() == PrecomputeConfig(device="cpu").identity()
    assert PrecomputeConfig(precision="bfloat16").identity() != PrecomputeConfig().identity()
    with pytest.raises(HodorError, match="`precision` must be one of"):
        PrecomputeConfig(precision="fp16")


def test_settings_written_before_precision_existed_read_as_they_ran():
    old = {k: v for k, v in PrecomputeConfig().to_dict().items() if k != "precision"}
    assert PrecomputeConfig.from_dict({**old, "device": "cuda:0"}).precision == "bfloat16"
    assert PrecomputeConfig.from_dict({**old, "device": "cpu"}).precision == "float32"
