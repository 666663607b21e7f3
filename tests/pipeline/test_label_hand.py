"""``label --hand leap``: a round of the LEAP Hand end to end (seed, SAPIEN, shards), and the hand in
every place a round records it."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow.parquet as pq

from schemas import validate
from schemas.manifest import RoundManifest
from tests.conftest import run_cli
from ugg.hand.registry import get_hand
from workers.dataset import Dataset


def test_a_leap_round_records_its_hand_in_every_row_and_in_its_inputs(leap_labelled_root):
    leap = get_hand("leap")
    shards = sorted((leap_labelled_root / "rounds" / "round-0000").glob("part-*.parquet"))
    assert len(shards) == 2
    table = validate(pq.read_table(shards[0]))
    assert set(table.column("hand").to_pylist()) == {"leap"}
    assert set(table.column("hand_digest").to_pylist()) == {leap.digest[:16]}
    assert table.schema.field("hand_pose").type.list_size == 25 and table.schema.field("squeezed_qpos").type.list_size == 16
    assert table.schema.metadata[b"ugg.schema_version"] == b"1.1"
    manifest = RoundManifest.from_json((leap_labelled_root / "rounds" / "round-0000" / "_manifest.json").read_text())
    assert manifest.inputs.hand == leap.identity and manifest.status == "complete"
    # Every row was prepared and simulated (no error), and the joints stay within the LEAP Hand's limits.
    rows = Dataset.open(str(leap_labelled_root)).grasps([0], ["hand_pose", "squeezed_qpos", "status"])
    assert rows.num_rows == 8 and set(rows.column("status").to_pylist()) == {"ok"}
    joints = np.asarray(rows.column("squeezed_qpos").to_pylist())
    assert (joints >= leap.joint_lower - 1e-6).all() and (joints <= leap.joint_upper + 1e-6).all()


def test_dataset_info_names_each_rounds_hand_and_sums_per_hand(leap_labelled_root):
    info = json.loads(run_cli("dataset", "info", "--root", str(leap_labelled_root), "--json").stdout)
    assert [r["hand"] for r in info["rounds"]] == ["leap"] and info["hands"]["leap"]["rows"] == 8
    assert json.loads(run_cli("dataset", "info", "--root", str(leap_labelled_root), "--json", "--hand", "shadow").stdout)["rows"] == 0


def test_a_round_holds_one_hand_and_unknown_or_foreign_hands_fail_in_one_line(leap_labelled_root, tmp_path):
    root = tmp_path / "root"
    shutil.copytree(leap_labelled_root, root)
    meshes = leap_labelled_root.parent / "meshes"
    # The same round with the ShadowHand is a round of other inputs: refused, naming the hand.
    other = run_cli("label", "--root", str(root), "--objects", str(meshes), "--generator", "seed:iterations=20,batch_size=4",
                    "--scales", "0.08", "--candidates-per-object", "4", "--shards", "2", "--executor", "inline", check=False)
    assert other.returncode != 0 and "other inputs" in other.stderr and "hand" in other.stderr
    unknown = run_cli("label", "--root", str(root), "--hand", "allegro", check=False)
    assert unknown.returncode == 2 and "'allegro'" in unknown.stderr and "leap" in unknown.stderr
    replay = run_cli("label", "--root", str(root), "--hand", "leap", "--generator", f"dexgraspnet:{tmp_path}", check=False)
    assert replay.returncode == 2 and "ShadowHand" in replay.stderr and len(replay.stderr.strip().splitlines()) == 1


def _splitting_seed(root) -> int:
    """A seed whose validation split (fraction 0.5) puts objects on both sides."""
    from workers.training_data import in_validation

    objects = set(Dataset.open(str(root)).grasps([0], ["object_id"]).column("object_id").to_pylist())
    return next(seed for seed in range(100) if 0 < sum(in_validation(o, seed, 0.5) for o in objects) < len(objects))


def test_a_discriminator_learns_leap_rows_records_its_hand_and_is_refused_by_another_hand(leap_labelled_root, tmp_path):
    from ugg.disc.model import load_discriminator

    out = tmp_path / "disc"
    train = ["--epochs", "1", "--batch-size", "4", "--validation-fraction", "0.5", "--seed", str(_splitting_seed(leap_labelled_root))]
    run_cli("train-disc", "--root", str(leap_labelled_root), "--hand", "leap", "--out", str(out), *train)
    model, document = load_discriminator(out)
    assert model.config.hand == "leap" and document["hand"] == get_hand("leap").identity
    assert model.joints_embedding.in_features == 16 and model.keypoint_identity.shape[0] == 1 + 71 + 4
    # No ShadowHand rounds to learn from; a LEAP discriminator does not rank ShadowHand candidates.
    none = run_cli("train-disc", "--root", str(leap_labelled_root), "--out", str(tmp_path / "x"), *train, check=False)
    assert none.returncode != 0 and "no labelled rounds of hand 'shadow'" in none.stderr
    refused = run_cli("label", "--root", str(tmp_path / "other"), "--objects", "builtin:1", "--disc", str(out), check=False)
    assert refused.returncode == 2 and "hand 'leap', not 'shadow'" in refused.stderr
