"""DINOv2 backbones loaded through load_backbone's real path from checkpoints saved to disk: register tokens."""

import numpy as np
import pytest
import torch

from hodor_pre.backbone import Dinov2Backbone, load_backbone
from hodor_pre.models import Provenance
from hodor_schemas import HodorError

TINY_DINOV2 = dict(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64, patch_size=14, image_size=56)


@pytest.fixture(scope="module")
def registers_dir(tmp_path_factory):
    from transformers import Dinov2WithRegistersConfig, Dinov2WithRegistersModel

    torch.manual_seed(0)
    model = Dinov2WithRegistersModel(Dinov2WithRegistersConfig(**TINY_DINOV2, num_register_tokens=4))
    with torch.no_grad():  # saved as zeros, the registers would not show whether they were loaded
        model.embeddings.register_tokens.normal_()
    path = tmp_path_factory.mktemp("dinov2-with-registers")
    model.save_pretrained(path)
    return path


def test_registers_checkpoint_loads_as_its_own_class(registers_dir):
    from transformers import Dinov2WithRegistersModel

    bb = load_backbone(str(registers_dir), "cpu", (56, 84))
    assert type(bb.model) is Dinov2WithRegistersModel
    reference = Dinov2WithRegistersModel.from_pretrained(registers_dir).eval()
    assert torch.equal(bb.model.embeddings.register_tokens, reference.embeddings.register_tokens)
    x = torch.randn(2, 3, 56, 84)
    out = bb.encode(x)
    with torch.no_grad():
        tokens = reference(pixel_values=x).last_hidden_state  # (2, 1 + 4 + 4 * 6, 32)
    assert out.patches.shape == (2, 4, 6, 32)
    assert torch.allclose(out.scene, tokens[:, 0], atol=1e-5)
    # The grid is exactly the patch tokens after CLS and the 4 registers, in row-major order.
    assert torch.allclose(out.patches, tokens[:, 5:].reshape(2, 4, 6, 32), atol=1e-5)


def test_token_count_that_does_not_fit_the_grid_is_an_error():
    from transformers import Dinov2Config, Dinov2Model

    # A plain DINOv2 told it has registers (what loading a registers checkpoint as Dinov2Model gives): its
    # 1 + 16 tokens, less 1 + 4, would reshape into a 4 x 4 grid 24 wide instead of failing.
    config = Dinov2Config(**TINY_DINOV2)
    config.num_register_tokens = 4
    with pytest.raises(HodorError, match="tokens, not 1 \\+ 4 registers \\+ 4 x 4 patches") as err:
        Dinov2Backbone(Dinov2Model(config), Provenance(id="plain"), (56, 56), "cpu")
    assert "\n" not in str(err.value)


def test_plain_dinov2_checkpoint_still_loads(tmp_path):
    from transformers import Dinov2Config, Dinov2Model

    Dinov2Model(Dinov2Config(**TINY_DINOV2)).save_pretrained(tmp_path)
    bb = load_backbone(str(tmp_path), "cpu", (56, 56))
    assert type(bb.model) is Dinov2Model and bb.grid_for((40, 40)) == (4, 4)
    assert bb(np.zeros((1, 40, 40, 3), np.uint8)).patches.shape == (1, 4, 4, 32)


def test_a_resized_backbone_sees_frames_at_its_size_on_the_same_weights():
    frames = np.random.default_rng(0).integers(0, 256, (2, 40, 60, 3), dtype=np.uint8)
    wide = load_backbone("tiny-random", "cpu", (28, 42), seed=3)
    resized = load_backbone("tiny-random", "cpu", 56, seed=3).resized((28, 42))
    assert resized.input_size == (28, 42) and resized.input_size_for((40, 60)) == (28, 42)
    got, want = resized(frames), wide(frames)
    assert got.patches.shape == want.patches.shape == (2, 2, 3, resized.slot_dim)  # 28 x 42 at patch 14
    torch.testing.assert_close(got.patches, want.patches)
    torch.testing.assert_close(got.scene, want.scene)
    original = load_backbone("tiny-random", "cpu", 56, seed=3)
    assert original.resized(28).model is original.model and original.input_size == 56  # shared, the original unchanged
