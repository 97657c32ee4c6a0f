"""The official SAM checkpoints: looked up in $HODOR_MODEL_DIR, downloaded there unless HF_HUB_OFFLINE is set,
through a temporary file that is renamed only once complete and of the official MD5 (the download is faked)."""

import hashlib
import io

import pytest

from hodor_pre import segmentation
from hodor_pre.segmentation import DOWNLOAD_TIMEOUT_S, SAM_CHECKPOINTS, resolve_sam_checkpoint
from hodor_schemas import HodorError


@pytest.fixture
def model_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("HODOR_MODEL_DIR", str(tmp_path))
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    return tmp_path


def _fake_download(payload: bytes, then: Exception | None = None):
    calls = []

    def download(url, dest):
        calls.append(url)
        dest.write_bytes(payload)
        if then is not None:
            raise then
    download.calls = calls
    return download


def test_offline_nothing_is_downloaded_and_the_error_names_the_model_dir(model_dir, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    fake = _fake_download(b"")
    monkeypatch.setattr(segmentation, "download", fake)
    with pytest.raises(HodorError, match=r"not in \$HODOR_MODEL_DIR .* HF_HUB_OFFLINE") as err:
        resolve_sam_checkpoint("vit_b")
    assert "\n" not in str(err.value) and str(model_dir) in str(err.value)
    assert fake.calls == [] and list(model_dir.iterdir()) == []


def test_the_official_digests_are_those_the_file_names_carry():
    for filename, url, md5 in SAM_CHECKPOINTS.values():
        assert url.endswith("/" + filename) and filename.removesuffix(".pth").rsplit("_", 1)[1] == md5[:6] and len(md5) == 32


def test_a_download_with_another_digest_is_refused_and_leaves_nothing(model_dir, monkeypatch):
    monkeypatch.setattr(segmentation, "download", _fake_download(b"not a checkpoint"))
    with pytest.raises(HodorError, match=f"has MD5 {hashlib.md5(b'not a checkpoint').hexdigest()}, not the official 01ec64d2") as err:
        resolve_sam_checkpoint("vit_b")
    assert "\n" not in str(err.value)
    assert list(model_dir.iterdir()) == []  # neither the checkpoint nor a partial file


def test_a_download_cut_off_leaves_nothing(model_dir, monkeypatch):
    monkeypatch.setattr(segmentation, "download", _fake_download(b"half", then=TimeoutError("timed out")))
    with pytest.raises(HodorError, match="cannot be downloaded here .*timed out"):
        resolve_sam_checkpoint("vit_b")
    assert list(model_dir.iterdir()) == []


def test_a_complete_download_is_renamed_into_place(model_dir, monkeypatch):
    payload = b"official bytes"
    filename, url, _ = SAM_CHECKPOINTS["vit_b"]
    monkeypatch.setitem(SAM_CHECKPOINTS, "vit_b", (filename, url, hashlib.md5(payload).hexdigest()))
    fake = _fake_download(payload)
    monkeypatch.setattr(segmentation, "download", fake)
    assert resolve_sam_checkpoint("vit_b") == ("vit_b", model_dir / filename)
    assert (model_dir / filename).read_bytes() == payload and [p.name for p in model_dir.iterdir()] == [filename]
    assert resolve_sam_checkpoint("vit_b")[1] == model_dir / filename and fake.calls == [url]  # found, not fetched again


def test_download_uses_a_timeout(tmp_path, monkeypatch):
    import urllib.request

    seen = {}

    class Response(io.BytesIO):
        headers = {"Content-Length": "5"}

    def urlopen(url, timeout=None):
        seen["timeout"] = timeout
        return Response(b"bytes")

    monkeypatch.setattr(urllib.request, "urlopen", urlopen)
    segmentation.download("https://example.invalid/x.pth", tmp_path / "x")
    assert seen["timeout"] == DOWNLOAD_TIMEOUT_S and (tmp_path / "x").read_bytes() == b"bytes"
