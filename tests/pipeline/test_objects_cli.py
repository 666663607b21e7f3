import json
import shutil
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq

from schemas import validate
from tests.conftest import run_cli
from ugg.objects.mesh import read_obj_exact
from workers.catalogue import load_mesh_npz
from workers.dataset import Dataset
from workers.errors import read_errors
from workers.storage import Root


def test_builtin8_is_catalogued_then_fully_cached(builtin8_root, tmp_path):
    shared, first = builtin8_root
    root = tmp_path / "root"  # the shared catalogue is read-only: the second add runs on a copy
    shutil.copytree(shared, root)
    assert "8 requested, 0 cached, 8 prepared" in first.stderr
    catalogue = Dataset.open(root).catalogue()
    assert catalogue.num_rows == 8 * 5  # five default scales
    assert len(set(catalogue.column("object_id").to_pylist())) == 8
    assert set(catalogue.column("parts_method").to_pylist()) <= {"coacd", "convex_hull_fallback"}
    parts_before = sorted(p.name for p in (root / "cache" / "coacd").iterdir())
    assert len(parts_before) == 8

    second = run_cli("objects", "add", "builtin:8", "--root", str(root), "--executor", "inline")
    assert "8 requested, 8 cached, 0 prepared (0 decomposed" in second.stderr
    assert Dataset.open(root).catalogue().num_rows == 8 * 5
    assert sorted(p.name for p in (root / "cache" / "coacd").iterdir()) == parts_before


def test_objects_list_prints_every_object(builtin8_root):
    root, _ = builtin8_root
    lines = run_cli("objects", "list", "--root", str(root), "--json").stdout.splitlines()
    entries = [json.loads(line) for line in lines]
    assert [e["name"] for e in entries][:1] and len(entries) == 8
    assert all(e["scales"] == [0.06, 0.08, 0.1, 0.12, 0.15] for e in entries)
    table = run_cli("objects", "list", "--root", str(root)).stdout
    assert "8 objects" in table and "duck" in table
    # Piped, the table has no width limit: every id and source whole, one line per object.
    for entry in entries:
        [line] = [ln for ln in table.splitlines() if entry["object_id"] in ln]
        assert entry["source"] in line and entry["name"] in line


def _write_box(path, size=1.0, offset=0.0):
    import trimesh

    trimesh.creation.box(extents=(size, size * 0.6, size * 0.4)).apply_translation((offset, 0, 0)).export(path)


def test_bad_meshes_are_quarantined_and_the_good_ones_catalogued(tmp_path):
    meshes = tmp_path / "meshes"
    (meshes / "nested").mkdir(parents=True)
    _write_box(meshes / "good_box.obj")
    _write_box(meshes / "nested" / "good_long_box.stl", size=2.0, offset=3.0)
    (meshes / "corrupt.obj").write_text("v 0 0 0\nv 1 nonsense 0\nf 1 2 9\n")
    (meshes / "empty.ply").write_bytes(b"")
    (meshes / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 nan 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    (meshes / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n")
    root = tmp_path / "root"

    result = run_cli("objects", "add", str(meshes), "--root", str(root), "--executor", "inline", "--scales", "0.08")
    assert result.returncode == 0
    catalogue = Dataset.open(root).catalogue()
    assert sorted(catalogue.column("name").to_pylist()) == ["good_box", "nested/good_long_box"]
    errors = read_errors(Root.open(root), "objects")
    validate(errors, "errors")
    quarantined = dict(zip(errors.column("input").to_pylist(), errors.column("reason").to_pylist()))
    for bad in ("corrupt.obj", "empty.ply", "nan.obj", "flat.obj"):
        [(uri, reason)] = [(u, r) for u, r in quarantined.items() if u.endswith(bad)]
        assert bad in reason, reason
        assert f"quarantined {uri}" in result.stderr
    assert "4 quarantined" in result.stderr

    strict = run_cli("objects", "add", str(meshes), "--root", str(root), "--executor", "inline", "--scales", "0.08", "--strict", check=False)
    assert strict.returncode == 3
    assert "2 cached" in strict.stderr


def test_dexgraspnet_objects_keep_their_original_vertices(dexgraspnet_sample, tmp_path):
    root = tmp_path / "root"
    run_cli("objects", "add", f"dexgraspnet:{dexgraspnet_sample / 'meshdata'}", "--root", str(root), "--executor", "inline")
    store = Root.open(root)
    catalogue = Dataset(store).catalogue()
    assert set(catalogue.column("parts_method").to_pylist()) == {"source"}
    by_name = {row["name"]: row for row in catalogue.select(["name", "mesh_ref", "parts_count"]).to_pylist()}
    assert len(by_name) == 2
    for code, row in by_name.items():
        original, _faces = read_obj_exact(dexgraspnet_sample / "meshdata" / code / "coacd" / "decomposed.obj")
        vertices, _stored_faces = load_mesh_npz(store, row["mesh_ref"])
        assert np.array_equal(vertices, original) and vertices.tobytes() == original.tobytes()
        assert row["parts_count"] > 1


def test_catalogue_rows_are_keyed_by_the_parameters_that_shape_the_parts(tmp_path):
    """A new CoACD threshold adds rows (new parts); a new time budget does not (same parts)."""
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    _write_box(meshes / "box.obj")
    root = tmp_path / "root"
    base = ["objects", "add", str(meshes), "--root", str(root), "--executor", "inline", "--scales", "0.08"]
    run_cli(*base)
    parts = sorted(p.name for p in (root / "objects").iterdir())
    again = run_cli(*base, "--coacd-timeout", "77")
    assert "1 cached" in again.stderr and sorted(p.name for p in (root / "objects").iterdir()) == parts

    from orchestration.catalogue import add_objects
    from orchestration.runner import InlineRunner
    from workers.decompose import CoacdParams

    report = add_objects(str(root), str(meshes), runner=InlineRunner(), scales=(0.08,), coacd_params=CoacdParams(threshold=0.2))
    assert report.rows_written == 1 and report.cached == 0
    catalogue = Dataset.open(root).catalogue()
    assert catalogue.num_rows == 2 and len(set(catalogue.column("decompose_params").to_pylist())) == 2
    assert len(set(catalogue.column("parts_ref").to_pylist())) == 2


def test_catalogue_part_files_carry_the_schema(builtin8_root):
    root, _ = builtin8_root
    [part] = sorted((root / "objects").glob("objects-*.parquet"))
    assert pq.read_schema(part).metadata[b"ugg.table"] == b"objects"


def test_help_and_version_import_no_heavy_package():
    probe = (
        "import sys; from pipeline.cli import main\n"
        "for args in (['--help'], ['version'], ['label', '--help']):\n"
        "    try: main(args)\n"
        "    except SystemExit as e: assert e.code in (0, None), e.code\n"
        "heavy = sorted(m for m in ('torch', 'ray', 'sapien', 'pybullet', 'coacd', 'trimesh', 'pyarrow', 'mujoco') if m in sys.modules)\n"
        "print('HEAVY', heavy)"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert "HEAVY []" in out
