"""`ugg-pipeline train-disc` on real labelled shards: a checkpoint with its data digests, and a resume after a kill."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import run_cli
from ugg.disc.model import load_discriminator
from workers.dataset import Dataset

pytestmark = pytest.mark.slow

TRAIN = ["--epochs", "3", "--batch-size", "4", "--validation-fraction", "0.3", "--seed", "1"]


def test_train_disc_writes_a_checkpoint_with_its_shard_digests_split_and_metrics(small_labelled_root, tmp_path):
    out = tmp_path / "disc"
    result = run_cli("train-disc", "--root", str(small_labelled_root), "--out", str(out), *TRAIN)
    assert "error rows left out" in result.stderr and "% success" in result.stderr
    _model, document = load_discriminator(out)
    digests = document["data_digests"]
    expected = {r.path: r.sha256 for _, _, r in Dataset.open(small_labelled_root).manifest(0).shard_records()}
    assert digests["shards"] == expected
    split = digests["split"]
    assert split["validation_objects"] and set(split["train_objects"]).isdisjoint(split["validation_objects"])
    assert (out / "metrics.json").exists() and (out / "success_vs_threshold.png").exists()
    assert "auc" in json.dumps(json.loads((out / "metrics.json").read_text())).lower()


def test_a_killed_train_disc_resumes_and_ends_with_the_uninterrupted_weights(small_labelled_root, tmp_path):
    # Eight epochs: the kill lands right after the first, long before the last.
    train = [*TRAIN[2:], "--epochs", "8"]
    whole = tmp_path / "whole"
    run_cli("train-disc", "--root", str(small_labelled_root), "--out", str(whole), *train)
    killed = tmp_path / "killed"
    args = [sys.executable, "-m", "pipeline.cli", "train-disc", "--root", str(small_labelled_root), "--out", str(killed), *train]
    process = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 600
        while not (killed / "train-state" / "epoch-0001").exists():
            assert time.monotonic() < deadline and process.poll() is None, "no first epoch"
            time.sleep(0.05)
        os.killpg(process.pid, signal.SIGKILL)
    finally:
        process.wait(30)
    resumed = run_cli("train-disc", "--root", str(small_labelled_root), "--out", str(killed), *train)
    assert "resuming after epoch" in resumed.stderr
    assert (killed / "model.safetensors").read_bytes() == (whole / "model.safetensors").read_bytes()
    starts = json.loads((killed / "config.json").read_text())["run_starts"]
    assert starts[0] == 0 and len(starts) == 2 and 1 <= starts[1] < 8


def test_train_disc_refuses_a_round_that_is_not_there(small_labelled_root, tmp_path):
    result = run_cli("train-disc", "--root", str(small_labelled_root), "--rounds", "7", "--out", str(tmp_path / "x"), check=False)
    assert result.returncode == 2 and "no round 7" in result.stderr
