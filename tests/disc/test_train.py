"""Training on the real model: a known rule is learnt, random labels are not, and a killed run resumes exactly."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.disc.synthetic import batch_sources, synthetic_rows
from ugg.disc.metrics import METRICS_FILE, THRESHOLD_PLOT, TOP_N_PLOT
from ugg.disc.model import load_discriminator
from ugg.disc.scoring import score
from ugg.disc.train import STATE_FOLDER, train_discriminator
from ugg.models.checkpoint import CONFIG_FILE, WEIGHTS_FILE, CheckpointError

REPO = Path(__file__).resolve().parents[2]
TINY_MODEL = {"width": 32, "n_centres": 16, "group_size": 16, "heads": 4}


def _learn(tmp_path: Path, random_labels: bool, model: dict | None = None):
    train = synthetic_rows(64, 32, 256, seed=1, random_labels=random_labels)
    validation = synthetic_rows(16, 32, 256, seed=2, random_labels=random_labels, first_object=1000)
    train_batches, validation_batches = batch_sources(train, validation, batch_size=32, seed=0)
    config = {"model": {**TINY_MODEL, **(model or {})}, "epochs": 5, "torch_threads": 1}
    return train_discriminator(config, train_batches, validation_batches, tmp_path / "out"), validation


def test_learns_the_palm_distance_rule(tmp_path):
    result, validation = _learn(tmp_path, random_labels=False)
    assert 0.35 < validation["label"].mean() < 0.65  # the rule splits the rows, not a constant
    assert result.metrics["roc_auc"] > 0.9, result.history
    assert result.history[-1]["train_loss"] < result.history[0]["train_loss"]
    # The folder holds the model, the metrics and Fig. 8's plots.
    out = tmp_path / "out"
    for name in (WEIGHTS_FILE, CONFIG_FILE, METRICS_FILE, THRESHOLD_PLOT, TOP_N_PLOT):
        assert (out / name).is_file(), name
    written = json.loads((out / METRICS_FILE).read_text())
    assert written["roc_auc"] == result.metrics["roc_auc"]
    assert written["top_n_curve"]["groups"] == 16
    # Keeping the top 8 of 32 per object beats keeping all 32: the ranking is useful.
    curve = written["top_n_curve"]
    assert curve["success_rate"][curve["n"].index(8)] > curve["success_rate"][-1] + 0.2


def test_random_labels_stay_near_chance(tmp_path):
    result, _ = _learn(tmp_path, random_labels=True)
    assert 0.35 < result.metrics["roc_auc"] < 0.65, result.history


@pytest.mark.parametrize("random_labels", [False, True])
def test_the_signed_variant_learns_the_rule_with_normals_from_the_batches_and_not_random_labels(
    tmp_path, random_labels
):
    """The batches' ``normals`` reach the signed model in training and validation (it refuses to run without)."""
    result, _ = _learn(tmp_path, random_labels=random_labels, model={"hand_geometry": "keypoints-signed"})
    if random_labels:
        assert 0.35 < result.metrics["roc_auc"] < 0.65, result.history
    else:
        assert result.metrics["roc_auc"] > 0.9, result.history


def test_trained_checkpoint_loads_back_and_scores_identically(tmp_path):
    train = synthetic_rows(8, 16, 128, seed=3)
    validation = synthetic_rows(4, 16, 128, seed=4, first_object=100)
    train_batches, validation_batches = batch_sources(train, validation, batch_size=16, seed=0)
    config = {"model": TINY_MODEL, "epochs": 1, "torch_threads": 1}
    result = train_discriminator(config, train_batches, validation_batches, tmp_path / "out", data_digests={"a": "b"})
    loaded, document = load_discriminator(tmp_path / "out")
    assert document["data_digests"] == {"a": "b"} and document["config"]["train"]["epochs"] == 1
    inputs = (validation["points"], validation["hand_pose"], validation["anchors"], validation["anchor_mask"])
    expected = score(result.model, *inputs, normals=validation["normals"])
    assert score(loaded, *inputs, normals=validation["normals"]).tobytes() == expected.tobytes()


def test_training_runs_on_its_configured_threads_and_gives_the_callers_count_back(tmp_path):
    train = synthetic_rows(4, 16, 128, seed=3)
    validation = synthetic_rows(2, 16, 128, seed=4, first_object=100)
    train_batches, validation_batches = batch_sources(train, validation, batch_size=16, seed=0)
    seen = []

    def counting_batches(epoch, rank, world_size):
        seen.append(torch.get_num_threads())
        yield from train_batches(epoch, rank, world_size)

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        config = {"model": TINY_MODEL, "epochs": 1, "torch_threads": 1}
        train_discriminator(config, counting_batches, validation_batches, tmp_path / "out")
        assert seen == [1] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


_KILLED_RUN = """
import os, signal, sys
from tests.disc.synthetic import batch_sources, synthetic_rows
from tests.disc.test_train import _resume_setup
from ugg.disc.train import train_discriminator
config, train_batches, validation_batches = _resume_setup()
def dying_batches(epoch, rank, world_size):
    for index, batch in enumerate(train_batches(epoch, rank, world_size)):
        if epoch == 2 and index == 3:
            os.kill(os.getpid(), signal.SIGKILL)
        yield batch
train_discriminator(config, dying_batches, validation_batches, sys.argv[1])
"""


def _resume_setup():
    train = synthetic_rows(8, 16, 128, seed=5)
    validation = synthetic_rows(4, 16, 128, seed=6, first_object=100)
    train_batches, validation_batches = batch_sources(train, validation, batch_size=16, seed=0)
    return {"model": TINY_MODEL, "epochs": 4, "torch_threads": 1}, train_batches, validation_batches


def test_resume_after_a_kill_gives_the_same_weights(tmp_path):
    config, train_batches, validation_batches = _resume_setup()
    straight = train_discriminator(config, train_batches, validation_batches, tmp_path / "straight")
    assert straight.start_epoch == 0 and straight.epochs_done == 4

    killed = subprocess.run(
        [sys.executable, "-c", _KILLED_RUN, str(tmp_path / "killed")], cwd=REPO, capture_output=True, timeout=600
    )
    assert killed.returncode == -9, killed.stderr.decode()[-2000:]
    states = sorted(path.name for path in (tmp_path / "killed" / STATE_FOLDER).iterdir())
    assert states == ["epoch-0001", "epoch-0002"]

    resumed = train_discriminator(config, train_batches, validation_batches, tmp_path / "killed")
    assert resumed.start_epoch == 2 and resumed.epochs_done == 4
    assert load_discriminator(tmp_path / "killed")[1]["run_starts"] == [0, 2]
    assert (tmp_path / "killed" / WEIGHTS_FILE).read_bytes() == (tmp_path / "straight" / WEIGHTS_FILE).read_bytes()
    straight_history = [{k: v for k, v in e.items() if k != "train_samples_per_second"} for e in straight.history]
    resumed_history = [{k: v for k, v in e.items() if k != "train_samples_per_second"} for e in resumed.history]
    assert resumed_history == straight_history

    # A finished folder is not trained again; another config is refused, not mixed in.
    again = train_discriminator(config, train_batches, validation_batches, tmp_path / "killed")
    assert again.start_epoch == 4
    with pytest.raises(CheckpointError, match="another config"):
        train_discriminator({**config, "learning_rate": 0.01}, train_batches, validation_batches, tmp_path / "killed")


def test_unreadable_newest_state_falls_back_to_the_previous_one(tmp_path):
    config, train_batches, validation_batches = _resume_setup()
    config = {**config, "epochs": 2}
    train_discriminator(config, train_batches, validation_batches, tmp_path / "out")
    newest = tmp_path / "out" / STATE_FOLDER / "epoch-0002" / WEIGHTS_FILE
    newest.write_bytes(newest.read_bytes()[:100])  # torn by a crash
    resumed = train_discriminator(config, train_batches, validation_batches, tmp_path / "out")
    assert resumed.start_epoch == 1 and resumed.epochs_done == 2
    assert np.isfinite(resumed.history[-1]["train_loss"])


def test_an_epoch_without_batches_is_logged_not_a_crash(tmp_path):
    _, _, validation_batches = _resume_setup()
    lines = []
    result = train_discriminator(
        {"model": TINY_MODEL, "epochs": 1, "torch_threads": 1},
        lambda epoch, rank, world_size: iter(()),
        validation_batches,
        tmp_path / "out",
        log=lines.append,
    )
    assert result.history[0]["train_samples"] == 0 and result.history[0]["train_loss"] is None
    assert "train loss n/a" in lines[-1]


def test_a_warm_start_begins_from_the_given_weights_and_refuses_other_sizes(tmp_path):
    train = synthetic_rows(6, 16, 128, seed=5)
    validation = synthetic_rows(3, 16, 128, seed=6, first_object=100)
    train_batches, validation_batches = batch_sources(train, validation, batch_size=16, seed=0)
    first = train_discriminator({"model": TINY_MODEL, "epochs": 2, "torch_threads": 1}, train_batches,
                                validation_batches, tmp_path / "first")
    # A zero learning rate leaves the weights where they started: exactly the first run's, not a fresh init.
    frozen = {"model": {**TINY_MODEL, "init_seed": 7}, "epochs": 1, "learning_rate": 0.0, "min_learning_rate": 0.0,
              "torch_threads": 1}
    warm = train_discriminator(frozen, train_batches, validation_batches, tmp_path / "warm", init_from=tmp_path / "first")
    cold = train_discriminator(frozen, train_batches, validation_batches, tmp_path / "cold")
    first_weights, warm_weights, cold_weights = (m.state_dict() for m in (first.model, warm.model, cold.model))
    assert all(torch.equal(first_weights[name], warm_weights[name]) for name in first_weights)
    assert not all(torch.equal(first_weights[name], cold_weights[name]) for name in first_weights)
    _, document = load_discriminator(tmp_path / "warm")
    assert document["data_digests"]["init_from_weights_sha256"] == json.loads(
        (tmp_path / "first" / CONFIG_FILE).read_text())["weights_sha256"]
    wider = {"model": {**TINY_MODEL, "width": 48}, "epochs": 1, "torch_threads": 1}
    with pytest.raises(CheckpointError) as refused:
        train_discriminator(wider, train_batches, validation_batches, tmp_path / "wider", init_from=tmp_path / "first")
    assert "\n" not in str(refused.value) and "width 32 vs 48" in str(refused.value)
