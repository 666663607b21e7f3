"""End-to-end labelling rounds on real objects, the seed generator, SAPIEN and a real local Ray."""

from __future__ import annotations

import json
import os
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
from tests.conftest import run_cli

#: A round small enough for CI: 2 objects x 1 scale x 6 candidates, cheap seed optimisation.
SMALL = ["--objects", "builtin:2", "--scales", "0.1", "--candidates-per-object", "6", "--generator", "seed:iterations=40"]

pytestmark = pytest.mark.slow


def label(root: Path, *extra: str, executor: str = "ray", check: bool = True) -> subprocess.CompletedProcess:
    return run_cli("label", "--root", str(root), *SMALL, "--executor", executor, *extra, check=check)


def shards_of(root: Path, round_index: int = 0) -> list[Path]:
    return sorted((root / "rounds" / f"round-{round_index:04d}").glob("shard-*.parquet"))


def rows_without_timing(root: Path) -> pa.Table:
    tables = [pq.read_table(p).drop_columns(list(GRASPS_TIMING_COLUMNS)) for p in shards_of(root)]
    table = pa.concat_tables(tables).replace_schema_metadata(None)
    return table.sort_by("grasp_id")


def manifest(root: Path) -> RoundManifest:
    return RoundManifest.from_json((root / "rounds" / "round-0000" / "_manifest.json").read_text())


@pytest.fixture(scope="module")
def reference_round(builtin8_root, tmp_path_factory) -> Path:
    """An uninterrupted 4-shard round on 2 workers: the rows every other run must reproduce."""
    import shutil

    root = tmp_path_factory.mktemp("reference") / "root"
    shutil.copytree(builtin8_root[0], root)
    label(root, "--shards", "4", "--workers", "2")
    return root


def test_round_writes_valid_shards_a_complete_manifest_and_a_report(reference_round):
    shards = shards_of(reference_round)
    assert [p.name for p in shards] == [f"shard-{i:05d}-of-00004.parquet" for i in range(4)]
    total = 0
    for path in shards:
        table = validate(pq.read_table(path))
        total += table.num_rows
        assert set(table.column("backend").to_pylist()) == {"sapien-gravity-v1"}
        assert set(table.column("generator").to_pylist()) == {"seed-v2"}
    assert total == 2 * 6
    record = manifest(reference_round)
    assert record.status == "complete" and len(record.shards) == 4
    assert sum(s.rows for s in record.shards.values()) == total
    report = json.loads((reference_round / "reports" / "round-0000.json").read_text())
    assert report["rows"] == total and report["status"] == "complete"
    assert 0.0 <= report["success_rate"] <= 1.0


def test_identical_rerun_simulates_nothing_and_changes_no_byte(reference_round):
    before = {p.name: p.read_bytes() for p in shards_of(reference_round)}
    result = label(reference_round, "--shards", "4", "--workers", "2")
    assert {p.name: p.read_bytes() for p in shards_of(reference_round)} == before
    report = json.loads((reference_round / "reports" / "round-0000.json").read_text())
    assert report["trials_simulated"] == 0 and report["shards_skipped"] == 4
    assert "nothing simulated" in result.stderr


def test_same_seed_in_another_root_gives_the_same_rows(reference_round, catalogued_root):
    label(catalogued_root, "--shards", "4", executor="inline")
    assert rows_without_timing(catalogued_root).equals(rows_without_timing(reference_round))


def test_other_inputs_into_the_same_round_are_refused_without_force(reference_round, tmp_path):
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(reference_round, root)
    refused = label(root, "--shards", "4", "--seed", "7", executor="inline", check=False)
    assert refused.returncode == 2
    assert "differs in: seed" in refused.stderr and "--force" in refused.stderr


def test_a_damaged_shard_is_redone_and_the_rest_kept(reference_round, tmp_path):
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(reference_round, root)
    damaged, *others = shards_of(root)
    kept = {p.name: p.read_bytes() for p in others}
    damaged.write_bytes(b"not parquet")
    label(root, "--shards", "4", executor="inline")
    assert {p.name: p.read_bytes() for p in others} == kept
    validate(pq.read_table(damaged))
    assert rows_without_timing(root).equals(rows_without_timing(reference_round))


def _wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def _start_label(root: Path, *extra: str) -> subprocess.Popen:
    args = [sys.executable, "-m", "pipeline.cli", "--quiet", "label", "--root", str(root), *SMALL, *extra]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _simulate_workers() -> list[int]:
    out = subprocess.run(["pgrep", "-f", "ray::simulate"], capture_output=True, text=True).stdout
    return [int(pid) for pid in out.split()]


def test_sigkill_of_the_driver_mid_round_then_rerun_gives_the_uninterrupted_rows(reference_round, catalogued_root):
    driver = _start_label(catalogued_root, "--shards", "4", "--workers", "2")
    try:
        _wait_for(lambda: len(shards_of(catalogued_root)) >= 1, 600, "a first shard")
        driver.send_signal(signal.SIGKILL)
        driver.wait(30)
    finally:
        if driver.poll() is None:
            driver.kill()
    assert len(shards_of(catalogued_root)) < 4 or manifest(catalogued_root).status != "complete"
    label(catalogued_root, "--shards", "4", "--workers", "2")
    assert manifest(catalogued_root).status == "complete"
    assert rows_without_timing(catalogued_root).equals(rows_without_timing(reference_round))


def test_sigkill_of_a_trial_worker_retries_its_shard(reference_round, catalogued_root):
    driver = _start_label(catalogued_root, "--shards", "4", "--workers", "2")
    killed = []
    try:
        def kill_one() -> bool:
            for pid in _simulate_workers():
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                return True
            return False

        _wait_for(kill_one, 600, "a running simulate task")
        driver.wait(900)
    finally:
        if driver.poll() is None:
            driver.kill()
    assert killed and driver.returncode == 0, driver.stderr.read() if driver.stderr else ""
    record = manifest(catalogued_root)
    assert record.status == "complete"
    assert max(s.attempts for s in record.shards.values()) >= 2
    report = json.loads((catalogued_root / "reports" / "round-0000.json").read_text())
    assert report["retries"] >= 1
    assert rows_without_timing(catalogued_root).equals(rows_without_timing(reference_round))
