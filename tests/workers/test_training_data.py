"""Training batches from real labelled shards: split by object, error rows left out, every row once per epoch."""

from __future__ import annotations

import numpy as np
import pyarrow.compute as pc
import pytest

from workers.dataset import Dataset
from workers.training_data import GraspSource, in_validation, split_objects

pytestmark = pytest.mark.slow


@pytest.fixture
def labelled_root(small_labelled_root):
    return small_labelled_root


def test_every_kept_row_comes_once_per_epoch_in_a_seeded_order_with_its_objects_points(labelled_root):
    dataset = Dataset.open(labelled_root)
    source = GraspSource(dataset, None)
    ids = [i for b in source.batches(5, seed=1) for i in b["grasp_id"]]
    assert sorted(ids) == sorted(dataset.grasps(columns=["grasp_id"]).column("grasp_id").to_pylist())
    assert ids == [i for b in source.batches(5, seed=1) for i in b["grasp_id"]]
    assert ids != [i for b in source.batches(5, seed=2) for i in b["grasp_id"]]
    joined = dataset.grasps_with_objects(columns=["grasp_id", "object_id", "scale"], object_columns=["points"])
    points = {row["grasp_id"]: np.asarray(row["points"], np.float32) for row in joined.to_pylist()}
    batch = next(source.batches(4))
    for grasp, cloud in zip(batch["grasp_id"], batch["points"]):
        assert np.array_equal(points[grasp], cloud)
    assert batch["hand_pose"].shape == (4, 31) and batch["anchors"].shape == (4, 5, 3) and batch["anchor_mask"].all()


def test_normals_come_with_their_rows_only_when_asked_for(labelled_root):
    dataset = Dataset.open(labelled_root)
    assert "normals" not in next(GraspSource(dataset, None).batches(4))
    joined = dataset.grasps_with_objects(columns=["grasp_id", "object_id", "scale"], object_columns=["points", "normals"])
    catalogue = {row["grasp_id"]: row for row in joined.to_pylist()}
    batches = list(GraspSource(dataset, None, with_normals=True).batches(4, seed=1))
    plain = list(GraspSource(dataset, None).batches(4, seed=1))
    for batch, without in zip(batches, plain, strict=True):
        assert batch["normals"].shape == batch["points"].shape and batch["normals"].dtype == np.float32
        assert batch["points"].tobytes() == without["points"].tobytes() and batch["grasp_id"] == without["grasp_id"]
        for grasp, normals in zip(batch["grasp_id"], batch["normals"]):
            assert np.array_equal(np.asarray(catalogue[grasp]["normals"], np.float32), normals)
        np.testing.assert_allclose(np.linalg.norm(batch["normals"], axis=-1), 1.0, atol=1e-4)


def test_split_is_by_object_seeded_and_independent_of_rows(labelled_root):
    dataset = Dataset.open(labelled_root)
    split = split_objects(dataset, None, seed=3, fraction=0.5)
    assert set(split.train_objects).isdisjoint(split.validation_objects)
    assert len(split.train_objects) + len(split.validation_objects) == 4
    assert split == split_objects(dataset, None, seed=3, fraction=0.5)
    assert all(in_validation(o, 3, 0.5) for o in split.validation_objects)
    validation = GraspSource(dataset, None, objects=frozenset(split.validation_objects))
    seen = {o for b in validation.batches(3) for o in b["object_id"]}
    assert seen == set(split.validation_objects)


def test_rows_with_an_error_status_are_left_out_and_counted(labelled_root, tmp_path):
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    from schemas.manifest import RoundManifest

    root = tmp_path / "root"
    shutil.copytree(labelled_root, root)
    dataset = Dataset.open(root)
    path = dataset.shard_paths()[0]
    table = pq.read_table(root / path)
    status = pa.array(["simulation_error"] + ["ok"] * (table.num_rows - 1))
    pq.write_table(table.set_column(table.schema.get_field_index("status"), "status", status), root / path)
    # The manifest's digest of that shard is now stale: the reader still lists it (it trusts the manifest's list).
    RoundManifest.from_json((root / "rounds/round-0000/_manifest.json").read_text())
    counts = GraspSource(Dataset.open(root), None).counts()
    total = Dataset.open(root).grasps(columns=["status"]).num_rows
    assert counts["error_rows"] == 1 and counts["rows"] == total - 1
    kept = [g for b in GraspSource(Dataset.open(root), None).batches(4) for g in b["grasp_id"]]
    assert len(kept) == total - 1
    assert counts["positives"] == int(pc.sum(pc.cast(Dataset.open(root).grasps(
        columns=["success"], filter=pc.field("status") == "ok").column("success"), pa.int64())).as_py() or 0)


def test_held_out_objects_are_ids_or_catalogue_names_and_anything_else_is_refused(small_labelled_root):
    from ugg.errors import BadInput
    from workers.training_data import split_objects

    dataset = Dataset.open(str(small_labelled_root))
    catalogue = dataset.catalogue(["object_id", "name"])
    by_name = dict(zip(catalogue.column("name").to_pylist(), catalogue.column("object_id").to_pylist()))
    name, object_id = sorted(by_name.items())[0]
    by_id = split_objects(dataset, [0], seed=0, fraction=0.5, held_out=(object_id,))
    assert by_id.validation_objects == (object_id,) and object_id not in by_id.train_objects
    assert split_objects(dataset, [0], seed=0, fraction=0.5, held_out=(name,)) == by_id
    with pytest.raises(BadInput, match="'teddy' is neither an object id nor a catalogued name"):
        split_objects(dataset, [0], seed=0, fraction=0.5, held_out=("teddy",))
