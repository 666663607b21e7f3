"""Checkpoints: bit-for-bit round trips, and every untrusted file refused in one line without running any of it."""

from __future__ import annotations

import io
import json
import os
import pickle

import pytest
import torch

from ugg.models.checkpoint import (
    CONFIG_FILE,
    WEIGHTS_FILE,
    CheckpointError,
    checkpoint_files,
    load_checkpoint,
    load_checkpoint_files,
    save_checkpoint,
    sha256_hex,
)

KIND = "test-model"


def _tensors() -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(0)
    return {
        "layer.weight": torch.randn(4, 3, generator=generator),
        "layer.bias": torch.randn(4, generator=generator, dtype=torch.float64),
        "steps": torch.tensor([7], dtype=torch.int64),
        "rng": torch.Generator().manual_seed(5).get_state(),
        "view": torch.arange(10.0)[::2],  # a strided view must be written as its values
    }


def _config() -> dict:
    return {"kind": KIND, "config": {"width": 4}, "metrics": {"auc": 0.9}, "data_digests": {"shard-0": "ab" * 32}}


def _assert_same(loaded: dict[str, torch.Tensor], expected: dict[str, torch.Tensor]) -> None:
    assert sorted(loaded) == sorted(expected)
    for name, tensor in expected.items():
        assert loaded[name].dtype == tensor.dtype and loaded[name].shape == tensor.shape
        assert loaded[name].numpy().tobytes() == tensor.contiguous().numpy().tobytes(), name


def test_bytes_round_trip_bit_for_bit():
    files = checkpoint_files(_tensors(), _config())
    tensors, document = load_checkpoint_files(files[WEIGHTS_FILE], files[CONFIG_FILE], "mem://a", KIND)
    _assert_same(tensors, _tensors())
    assert document["weights_sha256"] == sha256_hex(files[WEIGHTS_FILE])
    assert document["schema_version"] == 1 and document["metrics"] == {"auc": 0.9}
    assert document["config"] == {"width": 4}
    # Same inputs give the same bytes.
    assert checkpoint_files(_tensors(), _config()) == files


def test_folder_round_trip_and_no_temporary_files_left(tmp_path):
    written = save_checkpoint(tmp_path / "ckpt", _tensors(), _config())
    assert sorted(os.listdir(tmp_path / "ckpt")) == [CONFIG_FILE, WEIGHTS_FILE]
    tensors, document = load_checkpoint(tmp_path / "ckpt", KIND)
    _assert_same(tensors, _tensors())
    assert document == written
    assert json.loads((tmp_path / "ckpt" / CONFIG_FILE).read_text()) == written


def _refusal(weights: bytes, config: bytes, kind: str = KIND) -> str:
    with pytest.raises(CheckpointError) as caught:
        load_checkpoint_files(weights, config, "store/ckpt", kind)
    message = str(caught.value)
    assert "\n" not in message and message.startswith("checkpoint store/ckpt/")
    return message


def _config_for(weights: bytes, **changes) -> bytes:
    document = json.loads(checkpoint_files(_tensors(), _config())[CONFIG_FILE])
    document["weights_sha256"] = sha256_hex(weights)
    document.update(changes)
    return json.dumps(document).encode()


class _RunsOnLoad:
    """Unpickling this creates a folder: the proof that a loader ran a file's code."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


def test_pickle_refused_and_not_run(tmp_path):
    marker = tmp_path / "pickle-ran"
    payload = pickle.dumps({"layer.weight": _RunsOnLoad(str(marker))})
    # The config vouches for the pickle's hash, so only the format check stands in the way.
    message = _refusal(payload, _config_for(payload))
    assert "model.safetensors" in message and "pickle" in message
    assert not marker.exists()


def test_torch_save_zip_refused(tmp_path):
    buffer = io.BytesIO()
    torch.save(_tensors(), buffer)
    payload = buffer.getvalue()
    assert "zip" in _refusal(payload, _config_for(payload))


def test_truncated_weights_refused():
    weights = checkpoint_files(_tensors(), _config())[WEIGHTS_FILE]
    for cut in (len(weights) - 1, len(weights) // 2, 20, 3, 0):
        truncated = weights[:cut]
        assert "truncated" in _refusal(truncated, _config_for(truncated)), cut


def test_wrong_hash_refused():
    files = checkpoint_files(_tensors(), _config())
    other = checkpoint_files({"layer.weight": torch.zeros(4, 3)}, _config())[WEIGHTS_FILE]
    message = _refusal(other, files[CONFIG_FILE])
    assert "sha256" in message and "does not match" in message


def test_wrong_kind_refused():
    files = checkpoint_files(_tensors(), _config())
    message = _refusal(files[WEIGHTS_FILE], files[CONFIG_FILE], kind="physics-discriminator")
    assert "config.json" in message and "'test-model'" in message


@pytest.mark.parametrize("field", ["kind", "config", "weights_sha256", "schema_version", "metrics", "data_digests"])
def test_missing_field_refused(field):
    files = checkpoint_files(_tensors(), _config())
    document = json.loads(files[CONFIG_FILE])
    del document[field]
    message = _refusal(files[WEIGHTS_FILE], json.dumps(document).encode())
    assert f"missing field(s) {field}" in message


def test_other_schema_version_and_non_json_config_refused():
    weights = checkpoint_files(_tensors(), _config())[WEIGHTS_FILE]
    assert "schema_version 99" in _refusal(weights, _config_for(weights, schema_version=99))
    assert "not JSON" in _refusal(weights, b"\x80\x04 not json")


def test_missing_file_in_folder_refused(tmp_path):
    save_checkpoint(tmp_path, _tensors(), _config())
    (tmp_path / WEIGHTS_FILE).unlink()
    with pytest.raises(CheckpointError, match=r"no model\.safetensors"):
        load_checkpoint(tmp_path, KIND)


def test_config_without_kind_cannot_be_written():
    with pytest.raises(ValueError, match="kind"):
        checkpoint_files(_tensors(), {"config": {}})
