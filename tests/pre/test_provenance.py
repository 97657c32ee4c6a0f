"""What a cache records of the transformers models it loaded: the snapshot commit of a hub id, resolved from a
Hugging Face cache laid out on disk, or the weights' sha256 of a local directory."""

import json
import os
import subprocess
import sys

import pytest

from hodor_pre.backbone import load_backbone
from hodor_pre.models import file_sha256

COMMIT = "0123456789abcdef0123456789abcdef01234567"


def _save_tiny_dinov2(path):
    from transformers import Dinov2Config, Dinov2Model

    config = Dinov2Config(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64, patch_size=14, image_size=28)
    Dinov2Model(config).save_pretrained(path)


@pytest.fixture
def hub_cache(tmp_path):
    """An offline Hugging Face cache holding `org/tiny-dinov2` at COMMIT, as the hub client lays it out."""
    repo = tmp_path / "hub" / "models--org--tiny-dinov2"
    _save_tiny_dinov2(repo / "snapshots" / COMMIT)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(COMMIT)
    return tmp_path


def test_hub_id_records_the_commit_of_the_snapshot_loaded(hub_cache):
    # The hub client reads its cache location and offline mode when imported: a fresh interpreter sees them.
    env = {**os.environ, "HF_HOME": str(hub_cache / "home"), "HF_HUB_CACHE": str(hub_cache / "hub"), "HF_HUB_OFFLINE": "1"}
    code = (
        "import json; from hodor_pre.backbone import load_backbone; "
        "print(json.dumps(load_backbone('org/tiny-dinov2', 'cpu', (28, 28)).provenance.as_dict()))"
    )
    run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout.splitlines()[-1]) == {"id": "org/tiny-dinov2", "revision": COMMIT}


def test_local_directory_records_the_sha256_of_its_weights(tmp_path):
    _save_tiny_dinov2(tmp_path)
    provenance = load_backbone(str(tmp_path), "cpu", (28, 28)).provenance
    assert provenance.revision == "local"
    assert provenance.sha256 == file_sha256(tmp_path / "model.safetensors")
