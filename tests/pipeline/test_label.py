"""End-to-end labelling rounds on real objects, the seed generator, SAPIEN and a real local Ray."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from schemas import GRASPS_TIMING_COLUMNS, validate
from schemas.manifest import RoundManifest
from tests.conftest import descendants, run_cli
from ugg.seed.generator import SeedGenerator

#: A round small enough for CI: 2 objects x 1 scale x 6 candidates, cheap seed optimisation in
#: blocks of 2 (so a round has several draws per object, and shard cuts can differ).
GENERATOR = "seed:iterations=40,batch_size=2"
SMALL = ["--scales", "0.1", "--generator", GENERATOR]

pytestmark = pytest.mark.slow


def label(root: Path, *extra: str, objects: str = "builtin:2", candidates: int = 6, executor: str = "ray",
          check: bool = True) -> subprocess.CompletedProcess:
    return run_cli("label", "--root", str(root), "--objects", objects, "--candidates-per-object", str(candidates),
                   *SMALL, "--executor", executor, *extra, check=check)


def shards_of(root: Path, round_index: int = 0) -> list[Path]:
    return sorted((root / "rounds" / f"round-{round_index:04d}").glob("part-*.parquet"))


def rows_by_id(root: Path) -> dict[str, dict]:
    """grasp_id → row (timing columns dropped) of every shard of round 0."""
    tables = [pq.read_table(p).drop_columns(list(GRASPS_TIMING_COLUMNS)) for p in shards_of(root)]
    table = pa.concat_tables(tables).replace_schema_metadata(None).drop_columns(["shard"])
    return {row["grasp_id"]: row for row in table.to_pylist()}


def manifest(root: Path) -> RoundManifest:
    return RoundManifest.from_json((root / "rounds" / "round-0000" / "_manifest.json").read_text())


def report(root: Path) -> dict:
    return json.loads((root / "reports" / "round-0000.json").read_text())


@pytest.fixture(scope="module")
def reference_round(builtin8_root, tmp_path_factory) -> Path:
    """An uninterrupted 4-shard round on 2 workers: the rows every other run must reproduce."""
    root = tmp_path_factory.mktemp("reference") / "root"
    shutil.copytree(builtin8_root[0], root)
    label(root, "--shards", "4", "--workers", "2")
    return root


def copy_of(root: Path, tmp_path: Path) -> Path:
    target = tmp_path / "copy"
    shutil.copytree(root, target)
    return target


def test_round_writes_valid_shards_a_complete_manifest_and_a_report(reference_round):
    shards = shards_of(reference_round)
    assert [p.name for p in shards] == [f"part-0000-shard-{i:05d}-of-00004.parquet" for i in range(4)]
    total = 0
    for path in shards:
        table = validate(pq.read_table(path))
        total += table.num_rows
        assert set(table.column("backend").to_pylist()) == {"sapien-gravity-v2"}
        assert set(table.column("generator").to_pylist()) == {SeedGenerator.id}
    assert total == 2 * 6
    record = manifest(reference_round)
    assert record.status == "complete" and len(record.parts) == 1 and record.parts[0].complete
    assert record.rows == total and set(record.drawn().values()) == {6}
    assert report(reference_round)["rows"] == total and report(reference_round)["status"] == "complete"


def test_identical_rerun_simulates_nothing_changes_no_byte_and_says_so(reference_round):
    before = {p.name: p.read_bytes() for p in shards_of(reference_round)}
    result = label(reference_round, "--shards", "4", "--workers", "2")
    assert {p.name: p.read_bytes() for p in shards_of(reference_round)} == before
    assert report(reference_round)["trials_simulated"] == 0 and report(reference_round)["shards_skipped"] == 4
    [line] = result.stderr.splitlines()  # one line: no Ray start-up line, no table, no progress bars
    assert "nothing to do" in line and result.stdout == ""

    verbose = label(reference_round, "--shards", "4", "--verbose", "--json", executor="inline")
    assert "shards written / skipped" in verbose.stderr and "nothing to do" in verbose.stderr
    summary = json.loads(verbose.stdout)
    assert summary["trials_simulated"] == 0 and summary["rows"] == report(reference_round)["rows"]


@pytest.mark.parametrize("shards", ["1", "3"])
def test_the_same_candidates_whatever_the_shard_count_and_executor(reference_round, catalogued_root, shards):
    label(catalogued_root, "--shards", shards, executor="inline")
    assert len(shards_of(catalogued_root)) == int(shards)
    assert rows_by_id(catalogued_root) == rows_by_id(reference_round)


def test_other_objects_in_the_round_do_not_change_a_shared_objects_rows(reference_round, catalogued_root):
    label(catalogued_root, "--shards", "2", objects="builtin:3", executor="inline")
    three = rows_by_id(catalogued_root)
    two = rows_by_id(reference_round)
    assert len(three) == 3 * 6
    assert {k: three[k] for k in two} == two


def test_more_candidates_simulate_only_the_new_ones_and_keep_the_old_bytes(reference_round, tmp_path):
    root = copy_of(reference_round, tmp_path)
    before = {p.name: p.read_bytes() for p in shards_of(root)}
    label(root, "--shards", "2", candidates=8, executor="inline")
    assert report(root)["trials_simulated"] == 2 * 2  # 2 new per (object, scale)
    after = {p.name: p.read_bytes() for p in shards_of(root)}
    assert {k: after[k] for k in before} == before
    rows = rows_by_id(root)
    assert len(rows) == 2 * 8 and set(rows_by_id(reference_round)) <= set(rows)
    assert [len(p.draws) for p in manifest(root).parts] == [6, 2]


def test_adding_an_object_to_a_finished_round_labels_only_that_object(reference_round, tmp_path):
    root = copy_of(reference_round, tmp_path)
    before = {p.name: p.read_bytes() for p in shards_of(root)}
    label(root, "--shards", "4", objects="builtin:3", executor="inline")
    assert report(root)["trials_simulated"] == 6
    new = [p for p in shards_of(root) if p.name not in before]
    new_ids = {n for p in new for n in pq.read_table(p).column("object_id").to_pylist()}
    old_ids = {row["object_id"] for row in rows_by_id(reference_round).values()}
    assert len(new_ids) == 1 and not new_ids & old_ids
    assert {p.name: p.read_bytes() for p in shards_of(root) if p.name in before} == before


def test_other_inputs_into_the_same_round_are_refused_without_force(reference_round, tmp_path):
    root = copy_of(reference_round, tmp_path)
    refused = label(root, "--shards", "4", "--seed", "7", executor="inline", check=False)
    assert refused.returncode == 2
    assert "differs in: seed" in refused.stderr and "--force" in refused.stderr
    errors = root / "errors" / "round-0000"
    errors.mkdir(parents=True, exist_ok=True)
    (errors / "part-0000-shard-00000-of-00004.parquet").write_bytes(b"stale quarantine of the old round")
    label(root, "--shards", "1", "--seed", "7", "--force", executor="inline")
    assert len(shards_of(root)) == 1 and manifest(root).inputs.seed == 7
    assert not (errors / "part-0000-shard-00000-of-00004.parquet").exists()


def test_a_damaged_shard_is_redone_and_the_rest_kept(reference_round, tmp_path):
    root = copy_of(reference_round, tmp_path)
    damaged, *others = shards_of(root)
    kept = {p.name: p.read_bytes() for p in others}
    damaged.write_bytes(b"not parquet")
    label(root, "--shards", "4", executor="inline")
    assert {p.name: p.read_bytes() for p in others} == kept
    validate(pq.read_table(damaged))
    assert rows_by_id(root) == rows_by_id(reference_round)


def test_dataset_info_and_a_duckdb_query_agree(reference_round):
    import duckdb
    info = json.loads(run_cli("dataset", "info", "--root", str(reference_round), "--json").stdout)
    [round0] = info["rounds"]
    rows, rate = duckdb.sql(
        f"SELECT count(*), avg(success::INT) FROM '{reference_round}/rounds/round-0000/*.parquet'"
    ).fetchall()[0]
    assert round0["rows"] == rows == info["rows"] == 12
    assert round0["success_rate"] == pytest.approx(rate)
    assert info["objects"] == 8 and round0["objects"] == 2
    table = run_cli("dataset", "info", "--root", str(reference_round)).stdout
    assert "12 rows in 1 rounds" in table


def _wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def _start_label(root: Path, *extra: str, objects: str = "builtin:2", candidates: int = 6) -> subprocess.Popen:
    args = [sys.executable, "-m", "pipeline.cli", "--quiet", "label", "--root", str(root), "--objects", objects,
            "--candidates-per-object", str(candidates), *SMALL, *extra]
    # Its own session, so the whole process group (driver, embedded Ray) can be killed and nothing else.
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _kill_group(process: subprocess.Popen) -> None:
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait(30)


def test_sigkill_of_the_driver_mid_round_then_rerun_gives_the_uninterrupted_rows(reference_round, catalogued_root):
    driver = _start_label(catalogued_root, "--shards", "4", "--workers", "2")
    try:
        _wait_for(lambda: len(shards_of(catalogued_root)) >= 1, 600, "a first shard")
    finally:
        _kill_group(driver)
    assert len(shards_of(catalogued_root)) < 4 or manifest(catalogued_root).status != "complete"
    label(catalogued_root, "--shards", "4", "--workers", "2")
    assert manifest(catalogued_root).status == "complete"
    assert rows_by_id(catalogued_root) == rows_by_id(reference_round)


def test_sigkill_of_a_trial_worker_retries_its_shard(reference_round, catalogued_root):
    driver = _start_label(catalogued_root, "--shards", "4", "--workers", "2")
    killed = []
    try:
        def kill_one() -> bool:
            # Only this driver's own stage workers (ray::<stages> processes below it).
            for pid, cmdline in descendants(driver.pid):
                if cmdline.startswith("ray::sample_simulate_write"):
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                    return True
            return False

        _wait_for(kill_one, 600, "a running stage worker")
        driver.wait(900)
    finally:
        if driver.poll() is None:
            _kill_group(driver)
    assert killed and driver.returncode == 0, driver.stderr.read() if driver.stderr else ""
    record = manifest(catalogued_root)
    assert record.status == "complete"
    assert max(r.attempts for _, _, r in record.shard_records()) >= 2
    assert report(catalogued_root)["retries"] >= 1
    assert rows_by_id(catalogued_root) == rows_by_id(reference_round)


def test_a_second_driver_of_the_same_round_refuses_in_one_line_and_nothing_is_overwritten(builtin8_root, tmp_path):
    root = tmp_path / "root"
    shutil.copytree(builtin8_root[0], root)
    # The first driver optimises its grasps for longer, so that it still holds the round when the second comes.
    first = _start_label(root, "--shards", "2", "--workers", "1", "--generator", "seed:iterations=300,batch_size=2")
    try:
        _wait_for(lambda: (root / "rounds" / "round-0000" / "_lease.json").exists(), 300, "the first driver's lease")
        second = label(root, "--shards", "2", "--workers", "1", check=False)
        assert second.returncode == 75, second.stderr
        [line] = second.stderr.strip().splitlines()
        assert line.startswith("error: round 0") and "held by" in line
        assert first.wait(900) == 0, first.stderr.read() if first.stderr else ""
    finally:
        if first.poll() is None:
            _kill_group(first)
    assert manifest(root).status == "complete" and manifest(root).rows == 12
    assert not (root / "rounds" / "round-0000" / "_lease.json").exists()


def test_two_rounds_labelled_at_once_into_one_root_both_land(tmp_path):
    import trimesh

    from workers.dataset import Dataset

    root = tmp_path / "root"
    folders = []
    for name, mesh in (("boxes", trimesh.creation.box(extents=(1.0, 0.7, 0.5))), ("balls", trimesh.creation.icosphere(2))):
        folder = tmp_path / name
        folder.mkdir()
        mesh.export(folder / f"{name}.obj")
        folders.append(folder)
    runs = [
        _start_label(root, "--shards", "1", "--round", str(k), "--executor", "inline", objects=str(folder), candidates=2)
        for k, folder in enumerate(folders)
    ]
    for run in runs:
        assert run.wait(900) == 0, run.stderr.read()
    dataset = Dataset.open(root)
    assert dataset.rounds() == [0, 1]
    assert sorted(dataset.catalogue(["name"]).column("name").to_pylist()) == ["balls", "boxes"]
    assert [dataset.manifest(k).rows for k in (0, 1)] == [2, 2]


def test_a_shards_quarantine_survives_a_kill_of_the_driver_right_after_the_shard(builtin8_root, tmp_path):
    """The quarantine is written by the shard's worker before the shard: kill the driver as soon as the
    shard exists, rerun, and the quarantined item is listed (and the round completes)."""
    root = tmp_path / "root"
    shutil.copytree(builtin8_root[0], root)
    from ugg.objects.sources import resolve_objects
    from workers.dataset import Dataset

    in_round = {source.uri for source in resolve_objects("builtin:2")}
    catalogue = Dataset.open(root).catalogue(["object_id", "source", "parts_ref"])
    broken = sorted((r for r in catalogue.to_pylist() if r["source"] in in_round), key=lambda r: r["source"])[0]
    (root / broken["parts_ref"]).write_bytes(b"damaged convex parts")
    driver = _start_label(root, "--shards", "1", "--executor", "inline")
    try:
        _wait_for(lambda: len(shards_of(root)) >= 1, 600, "the shard")
    finally:
        _kill_group(driver)
    [errors] = sorted((root / "errors" / "round-0000").glob("part-*.parquet"))
    label(root, "--shards", "1", executor="inline")
    quarantined = validate(pq.read_table(errors), "errors")
    assert set(quarantined.column("object_id").to_pylist()) == {broken["object_id"]}  # one row per draw of it
    assert report(root)["errors"] >= 1 and manifest(root).status == "complete"
