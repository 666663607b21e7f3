"""`ugg-pipeline train-gen` and `generate` on real labelled shards: the three stages, the checkpoint's
data digests and held-out objects, a resume after SIGKILL, and the result used by `label --generator ugg:DIR`."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

from tests.conftest import run_cli
from workers.dataset import Dataset

pytestmark = pytest.mark.slow

TRAIN = ["--preset", "tiny", "--steps", "24", "--batch-size", "2", "--seed", "1"]


def _objects(root) -> list[str]:
    return sorted(set(Dataset.open(root).grasps(None, ["object_id"]).column("object_id").to_pylist()))


@pytest.fixture(scope="module")
def trained(gen_labelled_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "gen"
    args = [*TRAIN, "--held-out", _objects(gen_labelled_root)[0]]
    result = run_cli("train-gen", "--root", str(gen_labelled_root), "--out", str(out), *args)
    return out, result, args


def test_train_gen_writes_a_generator_with_its_data_split_and_stage_logs(gen_labelled_root, trained):
    from ugg.gen.model import load_generator

    out, result, _ = trained
    assert "successful rows" in result.stderr and "held out" in result.stderr
    model = load_generator(out)
    document = model.document
    digests = document["data_digests"]
    expected = {r.path: r.sha256 for _, _, r in Dataset.open(gen_labelled_root).manifest(0).shard_records()}
    assert digests["shards"] == expected
    split = digests["split"]
    held_out = _objects(gen_labelled_root)[0]
    assert split["validation_objects"] == [held_out] and held_out not in split["train_objects"]
    assert split["train_objects"]
    assert document["command"] == "ugg-pipeline train-gen" and document["config"]["preset"] == "tiny"
    chamfer = document["metrics"]["object_vae"]["chamfer"]
    assert chamfer["held_out_clouds"] >= 1 and chamfer["held_out_m"] > 0
    for stage, steps in (("hand_vae", 12), ("object_vae", 6), ("diffusion", 24)):
        log = [json.loads(line) for line in (out / "stages" / stage / "loss.jsonl").read_text().splitlines()]
        assert log[-1]["step"] == steps and (out / "stages" / stage / "loss.png").stat().st_size > 1000
    assert set(document["stage_weights"]) == {"hand_vae", "object_vae", "diffusion"}


def test_a_finished_train_gen_rerun_keeps_every_stage(gen_labelled_root, trained):
    out, _, args = trained
    before = (out / "model.safetensors").read_bytes()
    again = run_cli("train-gen", "--root", str(gen_labelled_root), "--out", str(out), *args)
    assert again.stderr.count("kept") == 3
    assert (out / "model.safetensors").read_bytes() == before


def test_a_killed_train_gen_resumes_to_the_uninterrupted_weights(gen_labelled_root, trained, tmp_path):
    whole, _, args = trained
    killed = tmp_path / "killed"
    command = [sys.executable, "-m", "pipeline.cli", "train-gen", "--root", str(gen_labelled_root), "--out", str(killed), *args]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 600
        while not (killed / "stages" / "diffusion" / "resume" / "LATEST").exists():
            assert time.monotonic() < deadline and process.poll() is None, "the diffusion stage saved no state"
            time.sleep(0.02)
        os.killpg(process.pid, signal.SIGKILL)
    finally:
        process.wait(30)
    assert not (killed / "model.safetensors").exists()
    resumed = run_cli("train-gen", "--root", str(gen_labelled_root), "--out", str(killed), *args)
    assert resumed.stderr.count("kept") == 2
    assert (killed / "model.safetensors").read_bytes() == (whole / "model.safetensors").read_bytes()


def test_rows_without_anchors_get_them_from_the_hand_surface_seeded_by_grasp_id(gen_labelled_root):
    from orchestration.train_gen import _with_anchors
    from workers.training_data import GraspSource

    batch = next(GraspSource(Dataset.open(gen_labelled_root), None).batches(2))
    stripped = {**batch, "anchors": np.zeros_like(batch["anchors"]), "anchor_mask": np.zeros(2, bool)}
    from ugg.hand.registry import get_hand

    shadow = get_hand("shadow")
    first, second = _with_anchors(stripped, shadow), _with_anchors(stripped, shadow)
    assert np.array_equal(first["anchors"], second["anchors"]) and np.abs(first["anchors"]).sum() > 0
    # each anchor is one of the object's own points
    for row in range(2):
        cloud = batch["points"][row]
        nearest = np.min(np.linalg.norm(cloud[None] - first["anchors"][row][:, None], axis=-1), axis=1)
        assert nearest.max() < 1e-6


def test_label_samples_from_the_trained_generator_and_generate_writes_each_mode(gen_labelled_root, trained, tmp_path):
    out, _, _ = trained
    spec = f"ugg:{out},steps=4,tta_steps=2,batch_size=2"
    root = tmp_path / "root"
    for part in ("objects", "cache"):  # the catalogue only, so CoACD is not run again; no rounds
        shutil.copytree(gen_labelled_root / part, root / part)
    run_cli("label", "--root", str(root), "--objects", "builtin:1", "--generator", spec, "--scales", "0.1",
            "--candidates-per-object", "2", "--shards", "1", "--executor", "inline")
    table = Dataset.open(root).grasps(None, ["generator", "generator_params", "contact_anchors", "status"])
    assert table.num_rows == 2 and set(table.column("generator").to_pylist()) == {"ugg-v4"}
    weights = json.loads((out / "config.json").read_text())["weights_sha256"]
    assert {json.loads(p)["checkpoint"] for p in table.column("generator_params").to_pylist()} == {weights}
    assert table.column("contact_anchors").null_count == 0
    for mode, extra in (("grasp", ["--root", str(gen_labelled_root)]), ("object", ["--root", str(gen_labelled_root)]),
                        ("joint", [])):
        target = tmp_path / mode
        run_cli("generate", "--mode", mode, "--generator", spec, "--count", "2", "--out", str(target), *extra)
        grasps = pq.read_table(target / "grasps.parquet")
        assert grasps.num_rows >= 2 and len(list((target / "points").glob("*.ply"))) >= 1
        assert json.loads((target / "generate.json").read_text())["mode"] == mode


def test_a_warm_start_keeps_its_vaes_and_latent_statistics_and_trains_the_denoiser(gen_labelled_root, trained, tmp_path):
    from ugg.gen.model import load_generator
    from ugg.models.checkpoint import load_checkpoint

    source, _, args = trained
    warm = tmp_path / "warm"
    result = run_cli("train-gen", "--root", str(gen_labelled_root), "--out", str(warm), "--init-from", str(source), *args)
    assert "VAEs and latent statistics kept" in result.stderr
    before, _ = load_checkpoint(source, "ugg-generator")
    after, document = load_checkpoint(warm, "ugg-generator")
    for prefix in ("hand_vae.", "object_vae."):
        names = sorted(name for name in before if name.startswith(prefix))
        assert names and all(before[name].numpy().tobytes() == after[name].numpy().tobytes() for name in names)
    assert any(not torch_equal(before[name], after[name]) for name in before if name.startswith("denoiser."))
    old, new = load_generator(source).codec.statistics, load_generator(warm).codec.statistics
    assert old.to_dict() == new.to_dict()
    assert document["metrics"]["hand_vae"] == {"kept_from": load_generator(source).weights_sha256}
    # Asked to, the VAEs train again and the statistics are measured anew.
    retrained = tmp_path / "retrained"
    run_cli("train-gen", "--root", str(gen_labelled_root), "--out", str(retrained), "--init-from", str(source),
            "--retrain-vaes", *args)
    again, _ = load_checkpoint(retrained, "ugg-generator")
    assert any(not torch_equal(before[name], again[name]) for name in before if name.startswith("hand_vae."))


def torch_equal(a, b) -> bool:
    return a.shape == b.shape and a.numpy().tobytes() == b.numpy().tobytes()
