"""``ugg-pipeline refresh`` and ``dataset compact`` end to end: real meshes, CoACD, seed generator, SAPIEN, Parquet.

Tiny rounds (one scale, two candidates, ten seed iterations, inline executor)
keep each refresh to seconds beyond CoACD.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pytest
import trimesh

from schemas import GRASPS_TIMING_COLUMNS
from tests.conftest import run_cli
from ugg.seed.generator import SeedGenerator
from workers.dataset import Dataset

pytestmark = pytest.mark.slow

TINY = ["--generator", "seed:iterations=10", "--scales", "0.1", "--candidates-per-object", "2", "--executor", "inline"]


def refresh(root: Path, source: Path, *extra: str, check: bool = False) -> subprocess.CompletedProcess:
    return run_cli("refresh", "--root", str(root), "--objects", str(source), *TINY, *extra, check=check)


def write_mesh(path: Path, mesh: trimesh.Trimesh) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(path)
    return path


def mtimes(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


def rows(dataset: Dataset) -> list[dict]:
    """Every grasp row without timing columns, sorted by id (row content, not file layout)."""
    table = dataset.grasps().drop_columns(list(GRASPS_TIMING_COLUMNS)).replace_schema_metadata(None)
    return sorted(table.to_pylist(), key=lambda r: r["grasp_id"])


@pytest.fixture(scope="module")
def first_refresh(tmp_path_factory) -> tuple[Path, Path, subprocess.CompletedProcess]:
    """A source folder with one box, refreshed once into a fresh root."""
    base = tmp_path_factory.mktemp("refresh")
    source = base / "incoming"
    write_mesh(source / "box.obj", trimesh.creation.box((1.0, 0.6, 0.4)))
    root = base / "root"
    result = refresh(root, source)
    return root, source, result


def copy_of(first_refresh, tmp_path: Path) -> tuple[Path, Path]:
    root, source, _ = first_refresh
    shutil.copytree(root, tmp_path / "root")
    shutil.copytree(source, tmp_path / "incoming")
    return tmp_path / "root", tmp_path / "incoming"


def test_first_refresh_labels_the_source_and_writes_version_1(first_refresh):
    root, _, result = first_refresh
    assert result.returncode == 0, result.stderr
    dataset = Dataset.open(str(root))
    assert dataset.versions() == [1]
    version = dataset.version(1)
    assert version.parent is None and version.rows == 2 and len(version.catalogue) == 1
    assert version.generator == SeedGenerator.id and version.backend.startswith("sapien") and version.protocol
    assert len(version.changed["new_objects"]) == 1
    assert dataset.rounds() == [0] and dataset.grasps().num_rows == 2


def test_a_second_refresh_with_nothing_new_touches_no_file_and_says_so_in_one_line(first_refresh, tmp_path):
    root, source = copy_of(first_refresh, tmp_path)
    before = mtimes(root)
    result = refresh(root, source)
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("nothing new"), result.stderr
    assert mtimes(root) == before


def test_a_newly_added_mesh_is_the_only_one_labelled_and_old_shards_keep_their_bytes(first_refresh, tmp_path):
    root, source = copy_of(first_refresh, tmp_path)
    old = Dataset.open(str(root))
    old_rows = rows(old)
    old_shards = {p: (root / p).read_bytes() for p in old.shard_paths()}
    write_mesh(source / "ball.obj", trimesh.creation.icosphere(subdivisions=2))

    result = refresh(root, source)
    assert result.returncode == 0, result.stderr
    dataset = Dataset.open(str(root))
    assert dataset.versions() == [1, 2]
    v2 = dataset.version(2)
    assert v2.parent == 1 and v2.changed["new_objects"] == [(source / "ball.obj").resolve().as_uri()]
    assert v2.changed["new_candidates"] == 2 and v2.rows == 4
    assert set(old_shards) < {s.path for s in v2.shards}
    assert all((root / p).read_bytes() == data for p, data in old_shards.items())
    new_rows = [r for r in rows(dataset) if r["grasp_id"] not in {o["grasp_id"] for o in old_rows}]
    assert {r["object_name"] for r in new_rows} == {"ball"} and len(new_rows) == 2
    # The catalogue grew by the ball only: the box was not prepared again.
    assert len(v2.catalogue) == 2 and dataset.catalogue(["object_id"]).num_rows == 2


def test_a_copied_source_folder_is_recognised_by_content_and_there_is_nothing_to_do(first_refresh, tmp_path):
    root, source = copy_of(first_refresh, tmp_path)  # every file under another name now
    before = mtimes(root)
    result = refresh(root, source)
    assert result.returncode == 0 and result.stderr.strip().startswith("nothing new"), result.stderr
    assert mtimes(root) == before


def test_a_mesh_changed_under_the_same_name_is_a_new_object(tmp_path):
    source, root = tmp_path / "incoming", tmp_path / "root"
    write_mesh(source / "box.obj", trimesh.creation.box((1.0, 0.6, 0.4)))
    assert refresh(root, source).returncode == 0
    old_ids = set(Dataset.open(str(root)).catalogue(["object_id"]).column("object_id").to_pylist())
    write_mesh(source / "box.obj", trimesh.creation.box((1.0, 0.3, 0.3)))
    result = refresh(root, source)
    assert result.returncode == 0, result.stderr
    dataset = Dataset.open(str(root))
    v2 = dataset.version(2)
    assert v2.changed["changed_objects"] == [(source / "box.obj").resolve().as_uri()]
    new_ids = set(dataset.catalogue(["object_id"]).column("object_id").to_pylist()) - old_ids
    assert len(new_ids) == 1
    assert set(dataset.grasps(columns=["object_id"]).column("object_id").to_pylist()) == old_ids | new_ids


def test_a_bad_mesh_is_partial_exit_3_with_the_good_one_labelled_and_not_retried_while_unchanged(first_refresh, tmp_path):
    root, source = copy_of(first_refresh, tmp_path)
    write_mesh(source / "ball.obj", trimesh.creation.icosphere(subdivisions=2))
    (source / "broken.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 3\n")  # a face that names a missing vertex
    result = refresh(root, source)
    assert result.returncode == 3, result.stderr
    dataset = Dataset.open(str(root))
    names = set(dataset.grasps(columns=["object_name"]).column("object_name").to_pylist())
    assert names == {"box", "ball"}
    assert dataset.version(2).changed["quarantined"][0].startswith((source / "broken.obj").resolve().as_uri())
    assert dataset.errors("objects").num_rows == 1

    before = mtimes(root)
    again = refresh(root, source)
    assert again.returncode == 0 and "1 quarantined source(s) unchanged" in again.stderr, again.stderr
    assert mtimes(root) == before


def test_a_second_refresh_while_one_holds_the_root_exits_75_in_one_line(first_refresh, tmp_path):
    from workers.lease import Lease
    from workers.storage import Root

    root, source = copy_of(first_refresh, tmp_path)
    write_mesh(source / "ball.obj", trimesh.creation.icosphere(subdivisions=2))
    before = mtimes(root)
    # The holder is another live process: a real refresh started first, caught while it holds the lease.
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from workers.lease import Lease; from workers.storage import Root\n"
         f"with Lease(Root.open({str(root)!r}), '_refresh.lease.json', what='refresh'):\n"
         "    print('held', flush=True); time.sleep(120)"],
        stdout=subprocess.PIPE, text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        result = refresh(root, source)
    finally:
        holder.kill()
        holder.wait()
    assert result.returncode == 75, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "held by" in lines[0], result.stderr
    assert {k: v for k, v in mtimes(root).items() if k != "_refresh.lease.json"} == before
    # The killed holder's lease is taken over at once (same host, process gone): the refresh goes on.
    with Lease(Root.open(str(root)), "_refresh.lease.json", what="refresh"):
        pass
    assert refresh(root, source).returncode == 0


def test_versions_are_immutable_and_a_pinned_read_equals_its_time(first_refresh, tmp_path):
    from schemas.dataset_version import VersionError

    root, source = copy_of(first_refresh, tmp_path)
    v1_bytes = (root / "versions" / "v0001.json").read_bytes()
    pinned_rows = rows(Dataset.open(str(root), version=1))
    pinned_catalogue = Dataset.open(str(root), version=1).catalogue(["object_id", "scale"]).to_pylist()
    write_mesh(source / "ball.obj", trimesh.creation.icosphere(subdivisions=2))
    assert refresh(root, source).returncode == 0

    assert (root / "versions" / "v0001.json").read_bytes() == v1_bytes
    at_1 = Dataset.open(str(root), version=1)
    assert rows(at_1) == pinned_rows and at_1.catalogue(["object_id", "scale"]).to_pylist() == pinned_catalogue
    assert len(rows(Dataset.open(str(root), version=2))) == len(pinned_rows) + 2
    info = json.loads(run_cli("dataset", "info", "--root", str(root), "--version", "1", "--json").stdout)
    assert info["version"] == 1 and info["rows"] == len(pinned_rows) and [v["version"] for v in info["versions"]] == [1, 2]

    # A file changed under a version is refused, naming it.
    shard = root / Dataset.open(str(root)).version(1).shards[0].path
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(VersionError, match="changed"):
        Dataset.open(str(root), version=1)


def test_compaction_keeps_every_row_old_versions_read_until_prune_and_nothing_is_relabelled(first_refresh, tmp_path):
    from schemas.dataset_version import VersionError

    root, source = copy_of(first_refresh, tmp_path)
    for index in range(2):
        write_mesh(source / f"ball{index}.obj", trimesh.creation.icosphere(subdivisions=1 + index))
        assert refresh(root, source).returncode == 0
    before = Dataset.open(str(root))
    shards_before = before.shard_paths()
    assert len(shards_before) >= 3
    all_rows = rows(before)
    last = before.versions()[-1]

    result = run_cli("dataset", "compact", "--root", str(root), "--target-rows", "1000")
    assert "compacted" in result.stderr, result.stderr
    after = Dataset.open(str(root))
    assert after.versions()[-1] == last + 1
    assert len(after.shard_paths()) == 1 and rows(after) == all_rows
    assert rows(Dataset.open(str(root), version=last + 1)) == all_rows
    assert rows(Dataset.open(str(root), version=last)) == all_rows  # the old files are still there

    run_cli("dataset", "compact", "--root", str(root), "--target-rows", "1000", "--prune")
    assert not any((root / p).exists() for p in shards_before)
    with pytest.raises(VersionError, match="gone"):
        Dataset.open(str(root), version=last)
    assert rows(Dataset.open(str(root), version=last + 1)) == all_rows
    # The round engine sees the compacted shard for the pruned ones: a refresh has nothing to do.
    before_mtimes = mtimes(root)
    again = refresh(root, source)
    assert again.returncode == 0 and again.stderr.strip().startswith("nothing new"), again.stderr
    assert mtimes(root) == before_mtimes
    assert pa.Table.from_pylist(rows(Dataset.open(str(root)))).num_rows == len(all_rows)


def test_relabel_only_when_asked_for_rows_of_an_older_backend_version(first_refresh, tmp_path):
    root, source = copy_of(first_refresh, tmp_path)
    manifest_path = root / "rounds" / "round-0000" / "_manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["package_versions"]["sapien"] = "0.0.1"  # as if labelled by an older SAPIEN
    manifest_path.write_text(json.dumps(manifest))

    plain = refresh(root, source)
    assert plain.returncode == 0 and plain.stderr.strip().startswith("nothing new"), plain.stderr

    relabel = refresh(root, source, "--relabel")
    assert relabel.returncode == 0, relabel.stderr
    dataset = Dataset.open(str(root))
    assert dataset.rounds() == [0, 1]
    old = dataset.grasps([0], ["hand_pose"]).column("hand_pose").to_pylist()
    new = dataset.grasps([1], ["hand_pose"]).column("hand_pose").to_pylist()
    # The same candidates (same generator and seed), labelled again by the installed backend.
    assert len(new) == 2 and sorted(map(tuple, new)) == sorted(map(tuple, old))
    assert dataset.latest_version().changed["round"] == 1

    again = refresh(root, source, "--relabel")
    assert again.returncode == 0 and again.stderr.strip().startswith("nothing new"), again.stderr


def test_sigkill_during_a_refresh_then_rerun_completes_to_the_uninterrupted_version(first_refresh, tmp_path):
    import os
    import signal

    reference_root, reference_source = copy_of(first_refresh, tmp_path / "reference")
    killed_root, killed_source = copy_of(first_refresh, tmp_path / "killed")
    for source in (reference_source, killed_source):
        for index in range(2):
            write_mesh(source / f"ball{index}.obj", trimesh.creation.icosphere(subdivisions=1 + index))
    assert refresh(reference_root, reference_source, "--shards", "2").returncode == 0

    args = [sys.executable, "-m", "pipeline.cli", "--quiet", "refresh", "--root", str(killed_root), "--objects",
            str(killed_source), *TINY, "--shards", "2"]
    driver = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        first_new_shard = killed_root / "rounds" / "round-0000"
        deadline = 600
        while deadline > 0 and len(list(first_new_shard.glob("part-0001-*.parquet"))) < 1 and driver.poll() is None:
            time.sleep(0.2)  # polling for the shard, not waiting for a result
            deadline -= 0.2
    finally:
        try:
            os.killpg(driver.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        driver.wait(30)
    assert Dataset.open(str(killed_root)).versions() == [1]  # killed before its version

    assert refresh(killed_root, killed_source, "--shards", "2").returncode == 0
    killed, reference = Dataset.open(str(killed_root)), Dataset.open(str(reference_root))
    assert killed.versions() == reference.versions() == [1, 2]
    v_killed, v_reference = killed.version(2), reference.version(2)
    assert [s.path for s in v_killed.shards] == [s.path for s in v_reference.shards]
    # Catalogue parts differ in bytes only by the source folder's name (each copy has its own).
    assert len(v_killed.catalogue) == len(v_reference.catalogue)
    columns = ["object_id", "scale", "points", "parts_ref"]
    assert killed.catalogue(columns).sort_by("object_id").equals(reference.catalogue(columns).sort_by("object_id"))
    assert rows(killed) == rows(reference)


def test_refresh_retrains_the_discriminator_once_enough_new_rows_arrived_and_scores_with_it(tmp_path):
    source = tmp_path / "incoming"
    for name, mesh in (("box", trimesh.creation.box((1.0, 0.6, 0.4))), ("ball", trimesh.creation.icosphere(2)),
                       ("can", trimesh.creation.cylinder(radius=0.4, height=1.0))):
        write_mesh(source / f"{name}.obj", mesh)
    root = tmp_path / "root"
    first = refresh(root, source, "--retrain-disc-after", "6", check=True)
    assert "retrained the discriminator" in first.stderr
    marker = json.loads((root / "checkpoints/disc/refresh/trained_rows.json").read_text())
    assert marker["rows"] == 6 and (Path(marker["checkpoint"]) / "model.safetensors").exists()
    # Two more rows (a new mesh): fewer than 6 new, so no retraining; the new candidates are scored.
    write_mesh(source / "pill.obj", trimesh.creation.capsule(radius=0.3, height=0.8))
    second = refresh(root, source, "--retrain-disc-after", "6", "--disc", marker["checkpoint"], "--round", "1",
                     check=True)
    assert "retrained" not in second.stderr
    scored = Dataset.open(root).grasps([1], ["disc_score"]).column("disc_score").to_pylist()
    assert scored and all(s is not None for s in scored)
