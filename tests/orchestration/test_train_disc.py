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


def test_train_disc_model_option_trains_that_model_and_refuses_unknown_fields(small_labelled_root, tmp_path):
    out = tmp_path / "pose"
    run_cli("train-disc", "--root", str(small_labelled_root), "--out", str(out), *TRAIN[2:], "--epochs", "1",
            "--model", '{"hand_geometry": "pose", "width": 32}')
    model, document = load_discriminator(out)
    assert model.config.hand_geometry == "pose" and model.config.width == 32
    assert document["config"]["model"]["hand_geometry"] == "pose"
    assert document["request"]["model"] == {"hand_geometry": "pose", "width": 32}
    for bad, message in (('{"colour": 1}', "unknown discriminator config key"), ('{"hand_geometry": "mesh"}', "hand_geometry"),
                         ("[1]", "JSON object")):
        refused = run_cli("train-disc", "--root", str(small_labelled_root), "--out", str(tmp_path / "bad"),
                          "--model", bad, check=False)
        assert refused.returncode == 2 and message in refused.stderr, refused.stderr
    assert not (tmp_path / "bad").exists()


def test_a_warm_start_trains_its_sources_model_even_one_stored_before_hand_geometry(small_labelled_root, tmp_path):
    from orchestration.train_disc import DiscTrainRequest, train_disc

    source = tmp_path / "source"
    train_disc(DiscTrainRequest(root=str(small_labelled_root), epochs=1, batch_size=4, validation_fraction=0.3, seed=1,
                                out=str(source), model={"hand_geometry": "pose", "width": 32}), log=lambda line: None)
    # As a checkpoint written before the field existed: its stored config lacks the key.
    document = json.loads((source / "config.json").read_text())
    del document["config"]["model"]["hand_geometry"]
    (source / "config.json").write_text(json.dumps(document))
    warm = tmp_path / "warm"
    train_disc(DiscTrainRequest(root=str(small_labelled_root), epochs=1, batch_size=4, validation_fraction=0.3, seed=1,
                                out=str(warm), init_from=str(source)), log=lambda line: None)
    model, _ = load_discriminator(warm)
    assert model.config.hand_geometry == "pose" and model.config.width == 32


def test_a_warm_start_from_a_tampered_checkpoint_is_refused_before_training(small_labelled_root, tmp_path):
    from orchestration.train_disc import DiscTrainRequest, train_disc
    from ugg.models.checkpoint import CheckpointError

    request = DiscTrainRequest(root=str(small_labelled_root), epochs=1, batch_size=4, validation_fraction=0.3, seed=1,
                               out=str(tmp_path / "source"))
    train_disc(request, log=lambda line: None)
    weights = tmp_path / "source" / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-1] ^= 1
    weights.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"model\.safetensors.*sha256"):
        train_disc(DiscTrainRequest(**{**request.__dict__, "out": str(tmp_path / "warm"), "init_from": str(tmp_path / "source")}),
                   log=lambda line: None)
    assert not (tmp_path / "warm").exists()


def test_train_disc_refuses_a_round_that_is_not_there(small_labelled_root, tmp_path):
    result = run_cli("train-disc", "--root", str(small_labelled_root), "--rounds", "7", "--out", str(tmp_path / "x"), check=False)
    assert result.returncode == 2 and "no round 7" in result.stderr


def test_label_with_disc_scores_every_candidate_and_keep_simulates_only_the_best(small_labelled_root, tmp_path):
    import shutil

    import numpy as np
    import pyarrow.parquet as pq

    root = tmp_path / "root"
    shutil.copytree(small_labelled_root, root)
    disc = tmp_path / "disc"
    run_cli("train-disc", "--root", str(root), "--out", str(disc), *TRAIN)
    meshes = small_labelled_root.parent / "meshes"
    common = ["label", "--root", str(root), "--objects", str(meshes), "--generator", "seed:iterations=10,batch_size=2",
              "--scales", "0.1", "--candidates-per-object", "3", "--shards", "2", "--executor", "inline", "--disc", str(disc)]
    run_cli(*common, "--round", "1")
    run_cli(*common, "--round", "2", "--keep", "1")

    def rows(k: int) -> list[dict]:
        paths = sorted((root / "rounds" / f"round-{k:04d}").glob("part-*.parquet"))
        return [r for p in paths for r in pq.read_table(p).select(["object_id", "hand_pose", "disc_score"]).to_pylist()]

    scored, kept = rows(1), rows(2)
    assert len(scored) == 4 * 3 and all(r["disc_score"] is not None for r in scored)
    assert len(kept) == 4 and json.loads((root / "reports" / "round-0002.json").read_text())["trials_simulated"] == 4
    for row in kept:  # the kept one is the best scored of its object's three (same seed, same draws)
        candidates = [r for r in scored if r["object_id"] == row["object_id"]]
        best = max(candidates, key=lambda r: r["disc_score"])
        assert np.array_equal(np.asarray(best["hand_pose"]), np.asarray(row["hand_pose"]))
    manifest = Dataset.open(root).manifest(2)
    assert manifest.inputs.scorer["keep"] == 1 and len(manifest.inputs.scorer["weights_sha256"]) == 64
    assert sum(manifest.drawn().values()) == 12
