"""Label rounds over user meshes and over the DexGraspNet sample (replayed grasps)."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
import pytest
import trimesh

from schemas import validate
from tests.conftest import run_cli
from workers.errors import read_errors
from workers.storage import Root

pytestmark = pytest.mark.slow


def test_a_folder_of_good_and_broken_meshes_labels_the_good_and_quarantines_the_broken(tmp_path):
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    trimesh.creation.box(extents=(1.0, 0.7, 0.5)).export(meshes / "box.obj")
    trimesh.creation.icosphere(subdivisions=2).export(meshes / "ball.stl")
    (meshes / "broken.obj").write_text("v 0 0 0\nf 1 2 3\n")
    (meshes / "empty.off").write_bytes(b"")
    root = tmp_path / "root"
    result = run_cli(
        "label", "--root", str(root), "--objects", str(meshes), "--generator", "seed:iterations=20",
        "--scales", "0.1", "--candidates-per-object", "2", "--shards", "2", "--executor", "inline",
    )
    names = set()
    for path in sorted((root / "rounds" / "round-0000").glob("part-*.parquet")):
        names |= set(validate(pq.read_table(path)).column("object_name").to_pylist())
    assert names == {"box", "ball"}
    errors = read_errors(Root.open(root), "objects")
    assert sorted(u.rsplit("/", 1)[-1] for u in errors.column("input").to_pylist()) == ["broken.obj", "empty.off"]
    assert "warning: quarantined" in result.stderr and "broken.obj" in result.stderr
    report = json.loads((root / "reports" / "round-0000.json").read_text())
    assert report["errors"] == 2 and report["rows"] == 4


def test_dexgraspnet_replay_labels_every_recorded_grasp_once_and_most_hold(dexgraspnet_sample, tmp_path):
    # One object (the bottle) keeps the test short; the benchmark runs both.
    code = "sem-Bottle-437678d4bc6be981c8724d5673a063a6"
    meshdata, dataset = tmp_path / "meshdata", tmp_path / "dataset"
    meshdata.mkdir()
    dataset.mkdir()
    (meshdata / code).symlink_to(dexgraspnet_sample / "meshdata" / code)
    (dataset / f"{code}.npy").symlink_to(dexgraspnet_sample / "dataset" / f"{code}.npy")
    root = tmp_path / "root"
    run_cli(
        "label", "--root", str(root), "--objects", f"dexgraspnet:{meshdata}", "--generator", f"dexgraspnet:{dataset}",
        "--shards", "2", "--workers", "2",
    )
    report = json.loads((root / "reports" / "round-0000.json").read_text())
    from ugg.hand.dexgraspnet import read_dexgraspnet_grasps

    recorded, _scales = read_dexgraspnet_grasps(dexgraspnet_sample / "dataset" / f"{code}.npy")
    assert report["rows"] == len(recorded)
    tables = [pq.read_table(p) for p in sorted((root / "rounds" / "round-0000").glob("part-*.parquet"))]
    ids = [i for t in tables for i in t.column("grasp_id").to_pylist()]
    assert len(set(ids)) == len(recorded)
    assert {t.column("generator")[0].as_py() for t in tables} == {"dexgraspnet-replay-v1"}
    assert report["success_rate"] >= 0.90, report


def test_recorded_trials_and_replay_write_mcap_files(catalogued_root, tmp_path):
    from mcap.reader import make_reader

    run_cli(
        "label", "--root", str(catalogued_root), "--objects", "builtin:1", "--generator", "seed:iterations=20",
        "--scales", "0.1", "--candidates-per-object", "2", "--shards", "1", "--executor", "inline", "--record-mcap", "1.0",
    )
    [shard] = sorted((catalogued_root / "rounds" / "round-0000").glob("part-*.parquet"))
    grasp_ids = pq.read_table(shard).column("grasp_id").to_pylist()
    recorded = sorted(p.stem for p in (catalogued_root / "mcap" / "round-0000").glob("*.mcap"))
    assert recorded == sorted(grasp_ids)

    out = tmp_path / "replay.mcap"
    result = run_cli("replay", "--root", str(catalogued_root), "--grasp-id", grasp_ids[0], "--out", str(out), "--direction", "+x")
    assert "direction +x" in result.stderr
    with out.open("rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        schemas = {s.name for s in summary.schemas.values()}
        assert {"foxglove.SceneUpdate", "foxglove.FrameTransform"} <= schemas
        assert summary.statistics.message_count > 2
    missing = run_cli("replay", "--root", str(catalogued_root), "--grasp-id", "nope", "--out", str(out), check=False)
    assert missing.returncode == 2 and "no grasp 'nope'" in missing.stderr
