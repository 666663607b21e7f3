"""Discriminator checkpoints as label's scorer: the shipped default and refused folders."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.factories import json_strings
from ugg.disc.scoring import score
from workers.scorers import DEFAULT_DISC, describe_scorer, load_scorer


def test_the_shipped_default_loads_by_its_recorded_hash_and_scores_in_0_1():
    identity = describe_scorer("default", keep=30)
    document = json.loads((DEFAULT_DISC / "config.json").read_text())
    assert identity.weights_sha256 == document["weights_sha256"] and identity.keep == 30
    assert (DEFAULT_DISC / "model.safetensors").stat().st_size <= 8 * 2**20
    held_out = document["data_digests"]["split"]["validation_objects"]
    assert held_out and not set(held_out) & set(document["data_digests"]["split"]["train_objects"])
    assert not [text for text in json_strings(document) if Path(text).is_absolute()], "a machine folder in config.json"
    model = load_scorer(identity)
    rng = np.random.default_rng(0)
    pose = np.zeros((4, 31), np.float32)
    pose[:, 3], pose[:, 7] = 1.0, 1.0  # identity rotation in rot6d
    directions = rng.normal(size=(2048, 3))
    normals = (directions / np.linalg.norm(directions, axis=1, keepdims=True)).astype(np.float32)
    cloud = 0.05 * normals  # a sphere of 5 cm with its outward normals
    if model.config.needs_normals:  # the catalogue's normals reach it, as in label --disc
        with pytest.raises(ValueError, match="normals"):
            score(model, cloud, pose)
    probabilities = score(model, cloud, pose, normals=normals)
    assert probabilities.shape == (4,) and ((probabilities > 0) & (probabilities < 1)).all()


def test_a_folder_that_is_not_a_discriminator_or_whose_weights_changed_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"no config\.json"):
        describe_scorer(str(tmp_path), None)
    (tmp_path / "config.json").write_text(json.dumps({"kind": "ugg-generator", "weights_sha256": "0" * 64}))
    with pytest.raises(ValueError, match="not a physics-discriminator checkpoint"):
        describe_scorer(str(tmp_path), None)
    copy = tmp_path / "copy"
    shutil.copytree(DEFAULT_DISC, copy)
    identity = describe_scorer(str(copy), None)
    data = bytearray((copy / "model.safetensors").read_bytes())
    data[-1] ^= 0xFF
    (copy / "model.safetensors").write_bytes(bytes(data))
    with pytest.raises(ValueError):
        load_scorer(identity)

