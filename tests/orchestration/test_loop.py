"""`ugg-pipeline loop` end to end on real rounds, real training and a real SIGKILL.

Three small primitive meshes (one of them held out), one scale, the seed
optimiser cut to 30 iterations for round 0, the ``tiny`` generator preset with
two training steps and cheap sampling for round 1, one discriminator epoch:
two rounds of every stage. One loop runs through; a second, on a copy of the
same catalogue, is killed with SIGKILL (its whole process group) while it is
in round 1 and rerun: it must end with the same loop manifest (timing fields
aside), the same shard rows, and the shards it had written before the kill
untouched. A finished loop's rerun does nothing.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from schemas import GRASPS_TIMING_COLUMNS
from schemas.loop_manifest import LOOP_STEPS, LoopManifest
from tests.conftest import run_cli

pytestmark = pytest.mark.slow

HELD_OUT = "ball"


def _loop_args(root: Path, meshes: Path, rounds: int = 2) -> list[str]:
    return ["loop", "--root", str(root), "--objects", str(meshes), "--rounds", str(rounds), "--preset", "tiny",
            "--generator", "seed:iterations=30,batch_size=2", "--scales", "0.1", "--candidates-per-object", "4",
            "--keep", "2", "--shards", "3", "--disc-epochs", "1", "--gen-steps", "2", "--gen-batch-size", "2",
            "--sampling", "steps=4,tta_steps=4,batch_size=4", "--held-out", HELD_OUT, "--executor", "inline"]


@pytest.fixture(scope="module")
def catalogue(tmp_path_factory) -> tuple[Path, Path]:
    """``(meshes, root)``: three primitives catalogued at one scale (CoACD on a box, a ball and a can is quick)."""
    import trimesh

    base = tmp_path_factory.mktemp("loop-catalogue")
    meshes = base / "meshes"
    meshes.mkdir()
    trimesh.creation.box(extents=(1.0, 0.7, 0.5)).export(meshes / "box.obj")
    trimesh.creation.icosphere(subdivisions=2).export(meshes / "ball.obj")
    trimesh.creation.cylinder(radius=0.4, height=1.0).export(meshes / "can.obj")
    root = base / "root"
    run_cli("objects", "add", str(meshes), "--root", str(root), "--scales", "0.1", "--executor", "inline")
    return meshes, root


@pytest.fixture(scope="module")
def finished_loop(catalogue, tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """A two-round loop run through without interruption."""
    meshes, catalogued = catalogue
    root = tmp_path_factory.mktemp("loop-through") / "root"
    shutil.copytree(catalogued, root)
    return root, run_cli(*_loop_args(root, meshes))


def _manifest(root: Path) -> LoopManifest:
    return LoopManifest.from_json((root / "loops" / "default" / "_loop.json").read_text())


def _shards(root: Path) -> dict[str, Path]:
    return {str(p.relative_to(root)): p for p in sorted((root / "rounds").glob("round-*/part-*.parquet"))}


def _rows(path: Path) -> list[dict]:
    return pq.read_table(path).drop_columns(list(GRASPS_TIMING_COLUMNS)).replace_schema_metadata(None).to_pylist()


def _config(root: Path, folder: str) -> dict:
    return json.loads((root / folder / "config.json").read_text())


def test_two_rounds_run_to_the_end_each_from_the_last_checkpoints_and_a_rerun_does_nothing(finished_loop, catalogue):
    root, result = finished_loop
    manifest = _manifest(root)
    assert manifest.status == "complete" and manifest.first_round == 0 and len(manifest.rounds) == 2
    assert all(s.status == "done" for r in manifest.rounds for s in r.steps)
    for step in LOOP_STEPS:
        assert f"round 2/2 (dataset round 1) {step}: done" in result.stderr
    assert "Traceback" not in result.stderr and "Warning" not in result.stderr, result.stderr
    first, second = manifest.rounds
    label0, label1 = first.step("label").outputs, second.step("label").outputs
    disc0, gen0 = first.step("train-disc").outputs, first.step("train-gen").outputs
    disc1, gen1 = second.step("train-disc").outputs, second.step("train-gen").outputs

    # Round 0 sampled with the seed optimiser; round 1 with generator 0, ranked by discriminator 0, top 2 of 4 kept.
    assert label0["generator"].startswith("seed") and label0["rows"] == 3 * 4 and label0["keep"] is None
    assert label1["generator"] == "ugg-v4" and label1["generator_sha256"] == gen0["weights_sha256"]
    assert label1["disc_sha256"] == disc0["weights_sha256"] and label1["keep"] == 2 and label1["rows"] == 3 * 2

    # The held-out object is labelled every round but never trains.
    [held] = manifest.held_out_objects
    assert label0["held_out"]["rows"] == 4 and label1["held_out"]["rows"] == 2
    for checkpoint in (disc0, disc1, gen0, gen1):
        split = _config(root, checkpoint["dir"])["data_digests"]["split"]
        assert split["validation_objects"] == [held] and held not in split["train_objects"]

    # Round 1's trainers warm-started from round 0's checkpoints and learnt from both rounds.
    disc1_config = _config(root, disc1["dir"])
    assert disc1_config["data_digests"]["init_from_weights_sha256"] == disc0["weights_sha256"]
    assert disc1_config["data_digests"]["rounds"] == [0, 1]
    assert _config(root, gen1["dir"])["training"]["init_from_sha256"] == gen0["weights_sha256"]
    assert _config(root, gen1["dir"])["data_digests"]["rounds"] == [0, 1]
    assert gen1["weights_sha256"] != gen0["weights_sha256"]
    report = second.step("report").outputs
    summary = json.loads((root / report["summary"]).read_text())
    assert [r["round"] for r in summary["rounds"]] == [0, 1] and summary["held_out_objects"] == [held]
    assert summary["round"]["success_held_out"] == label1["held_out"]["success"]
    # The loop's page shows every round so far and names the held-out object.
    page = (root / report["loop_html"]).read_text()
    assert "Per round" in page and "Held-out objects" in page and held in page
    assert (root / report["round_html"]).stat().st_size > 0 and report["round_html"].endswith("round-0001/report.html")

    # A rerun of the finished loop does nothing: no stage runs, no file changes.
    before = {path: p.read_bytes() for path, p in _shards(root).items()}
    manifest_bytes = (root / "loops" / "default" / "_loop.json").read_bytes()
    rerun = run_cli(*_loop_args(root, catalogue[0]))
    assert "all 2 rounds done" in rerun.stderr and "nothing to do" in rerun.stderr and "starting" not in rerun.stderr
    assert (root / "loops" / "default" / "_loop.json").read_bytes() == manifest_bytes
    assert {path: p.read_bytes() for path, p in _shards(root).items()} == before


def test_sigkill_in_round_1_then_rerun_ends_with_the_uninterrupted_manifest_and_shards(finished_loop, catalogue,
                                                                                        tmp_path):
    reference, _ = finished_loop
    meshes, catalogued = catalogue
    root = tmp_path / "root"
    shutil.copytree(catalogued, root)
    manifest_path = root / "loops" / "default" / "_loop.json"
    # Its own session, so that the whole process group can be killed and nothing else.
    driver = subprocess.Popen([sys.executable, "-m", "pipeline.cli", *_loop_args(root, meshes)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)

    def in_round_1() -> str | None:
        """The stage of round 1 that is running, once it has something to lose (label: a first shard)."""
        try:
            manifest = LoopManifest.from_json(manifest_path.read_text())
        except (OSError, ValueError):
            return None
        if len(manifest.rounds) < 2:
            return None
        running = [s.step for s in manifest.rounds[1].steps if s.status == "running"]
        if not running or (running[0] == "label" and not list((root / "rounds" / "round-0001").glob("part-*"))):
            return None
        return running[0]

    try:
        deadline = time.monotonic() + 600
        while in_round_1() is None:
            assert driver.poll() is None, f"the loop ended before it could be killed: {driver.stderr.read()}"
            assert time.monotonic() < deadline, "round 1 never started"
            time.sleep(0.05)
        os.killpg(driver.pid, signal.SIGKILL)
    finally:
        if driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
        driver.wait(30)
    assert driver.returncode == -signal.SIGKILL
    killed = _manifest(root)
    # The stage it was in when killed (the one polled may have finished in the instant before the kill;
    # in the moment between one stage's end and the next one's start, none is running).
    running = [s.step for s in killed.rounds[1].steps if s.status == "running"]
    assert killed.status == "running" and not killed.rounds[1].done and len(running) <= 1
    kept = {path: p.read_bytes() for path, p in _shards(root).items()}

    resumed = run_cli(*_loop_args(root, meshes))
    assert all(f"{stage}: resuming" in resumed.stderr for stage in running)
    assert "round 1/2 (dataset round 0) label: done" not in resumed.stderr  # round 0 was not run again
    assert _manifest(root).without_timing() == _manifest(reference).without_timing()
    shards, expected = _shards(root), _shards(reference)
    assert sorted(shards) == sorted(expected)
    for path in shards:
        assert _rows(shards[path]) == _rows(expected[path]), path
    # Shards written before the kill are never rewritten.
    assert all(shards[path].read_bytes() == data for path, data in kept.items())


def test_a_rerun_with_other_inputs_is_refused_in_one_line(finished_loop, catalogue):
    root, _ = finished_loop
    args = _loop_args(root, catalogue[0])
    args[args.index("--candidates-per-object") + 1] = "5"
    refused = run_cli(*args, check=False)
    assert refused.returncode == 2
    [line] = refused.stderr.strip().splitlines()
    assert line.startswith("error: loop 'default'") and "candidates_per_object" in line and "--force" in line


def test_patience_stops_the_loop_once_success_has_not_risen(finished_loop, catalogue, tmp_path):
    root = tmp_path / "root"
    shutil.copytree(finished_loop[0], root)
    first, second = (r.step("label").outputs["success"] for r in _manifest(root).rounds)
    assert second <= first, "this test needs round 1 no better than round 0 (tiny generator, two training steps)"
    # Asked for a third round with patience 1: round 1 did not rise above round 0, so the loop stops
    # before round 2 (and, its first two rounds being done, runs no stage).
    args = _loop_args(root, catalogue[0], rounds=3)
    stopped = run_cli(*args, "--patience", "1")
    assert "stopped early after dataset round 1: success has not risen for 1 round" in stopped.stderr
    assert "nothing to do" in stopped.stderr and "starting" not in stopped.stderr
    manifest = _manifest(root)
    assert manifest.status == "stopped" and len(manifest.rounds) == 2 and "in round 0" in manifest.stop_reason
    assert not (root / "rounds" / "round-0002").exists()
    # The stopping rule is not an input: the rerun was not refused, and the recorded inputs are unchanged.
    assert _manifest(root).inputs == _manifest(finished_loop[0]).inputs
