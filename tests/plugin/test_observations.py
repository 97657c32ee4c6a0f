"""The plugin's online encoding of several cameras (`ObservationEncoder`): the models are loaded once for all
cameras, and each camera's trees are the ones precompute wrote into the cache for it."""

import numpy as np
import torch

from hodor_pre import lerobot_io, pipeline
from hodor_schemas import EncoderRecord, open_cache, read_tree

torch.set_num_threads(1)


def test_cameras_share_the_models_and_each_gets_its_cached_trees(toy, monkeypatch):
    from lerobot_policy_hodor.observations import ObservationEncoder

    loads = []
    real = pipeline.load_backbone
    monkeypatch.setattr(pipeline, "load_backbone", lambda *a, **k: loads.append(a) or real(*a, **k))
    root = open_cache(toy.cache)
    record, cameras = EncoderRecord.from_dict(root.attrs), tuple(root.attrs["cameras"])
    assert cameras == ("observation.images.top", "observation.images.wrist")
    encoder = ObservationEncoder(record, cameras, "cpu", read_objects=(True, True))
    assert len(loads) == 1  # one backbone (and one SAM, detector and tracker) for both cameras

    src = lerobot_io.open_lerobot(str(toy.dataset), None, None, None)
    task = lerobot_io.episode_task(src, 0)
    times = lerobot_io.read_column(src, 0, "timestamp")
    frames = {cam: lerobot_io.decode_frames(src, 0, cam, times) for cam in cameras}  # (T, H, W, 3) uint8 each
    assert frames[cameras[0]].shape[1:3] != frames[cameras[1]].shape[1:3]  # 40 and 32 px: seen at different sizes
    for t in range(len(frames[cameras[0]])):
        batch = {cam: torch.from_numpy(frames[cam][t][None]).permute(0, 3, 1, 2).float() / 255 for cam in cameras}
        trees = encoder.encode({**batch, "task": [task]})
        for cam in cameras:
            written, got = read_tree(root, cam, slice(t, t + 1), masks=True), trees[cam]
            np.testing.assert_array_equal(got.object_valid, written.object_valid, err_msg=cam)
            np.testing.assert_array_equal(got.part_valid, written.part_valid, err_msg=cam)
            np.testing.assert_allclose(got.scene_feature, written.scene_feature.astype(np.float32), atol=4e-3, err_msg=cam)
            np.testing.assert_allclose(got.object_feature, written.object_feature.astype(np.float32), atol=4e-3, err_msg=cam)
