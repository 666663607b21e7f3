"""``ugg-pipeline eval`` end to end: a small real evaluation (seed generator cut to 30 steps, two
built-in objects, one scale, SAPIEN, the shipped discriminator), its JSON against numbers recomputed
from the evaluation's own shards, a rerun that labels nothing, and bad inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import run_cli
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

GENERATOR = "seed:iterations=30,batch_size=4"
CANDIDATES, KEEP = 4, 2
ARGS = ["--generator", GENERATOR, "--objects", "{meshes}", "--scales", "0.1", "--candidates-per-object", str(CANDIDATES),
        "--disc", "default", "--keep", str(KEEP), "--shards", "2", "--executor", "inline", "--name", "small"]


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    """ROOT with a box and a can catalogued at 0.1 (simple meshes: CoACD takes seconds and never times
    out, so their parts are cached and copied into the evaluation, not recomputed), evaluated once."""
    import trimesh

    base = tmp_path_factory.mktemp("eval")
    meshes = base / "meshes"
    meshes.mkdir()
    trimesh.creation.box(extents=(1.0, 0.7, 0.5)).export(meshes / "box.obj")
    trimesh.creation.cylinder(radius=0.4, height=1.0).export(meshes / "can.obj")
    root = base / "root"
    run_cli("objects", "add", str(meshes), "--root", str(root), "--scales", "0.1", "--executor", "inline")
    out = base / "table.json"
    first = run_cli("eval", "--root", str(root), *_args(meshes), "--json", str(out))
    return root, first, json.loads(out.read_text())


def _args(meshes) -> list[str]:
    return [a.format(meshes=meshes) for a in ARGS]


def test_eval_json_has_the_table_the_breakdown_and_what_was_evaluated(evaluated):
    root, first, document = evaluated
    report = root / "reports" / "eval-small"
    assert json.loads((report / "eval.json").read_text()) == document
    assert (report / "eval.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| disc |" in (report / "eval.md").read_text()
    for key in ("success", "success_all6", "q1", "pen_mm", "h_mean", "h_std", "h_mean_bits", "h_std_bits", "candidates"):
        assert document[key] == document["breakdown"]["disc"][key]
    assert set(document["breakdown"]) == {"raw", "disc"}  # the seed optimiser has no test-time adaptation
    assert document["breakdown"]["raw"]["candidates"] == 2 * CANDIDATES
    assert document["breakdown"]["disc"]["candidates"] == 2 * KEEP
    assert document["rounds"] == {"raw": 0, "disc": 0}
    assert document["dataset"] == str(root / "evals" / "small")
    assert document["generator"]["spec"] == GENERATOR and document["generator"]["checkpoint_sha256"] is None
    assert document["disc"]["keep"] == KEEP and len(document["disc"]["weights_sha256"]) == 64
    assert [o["name"] for o in document["objects"]] == ["box", "can"]
    assert set(document["per_object"]["raw"]) == {"box", "can"} and set(document["per_scale"]["raw"]) == {"0.1"}
    assert "copied from ROOT" in first.stderr
    # The evaluation's rounds are its own: ROOT holds no round, only the catalogue and the report.
    assert not (root / "rounds").exists()


def test_held_out_objects_are_those_the_discriminator_never_trained_on(evaluated):
    from workers.scorers import DEFAULT_DISC

    _, _, document = evaluated
    trained = set(json.loads((DEFAULT_DISC / "config.json").read_text())["data_digests"]["split"]["train_objects"])
    ids = {o["object_id"] for o in document["objects"]}
    assert document["held_out_objects"] == sorted(ids - trained)


def test_the_numbers_are_those_of_the_evaluations_shards(evaluated):
    from ugg.metrics.entropy import joint_angle_entropy
    from ugg.metrics.q1 import q1
    from workers.dataset import Dataset

    root, _, document = evaluated
    table = Dataset.open(str(root / "evals" / "small")).grasps_with_objects(
        [0], None, ("points", "normals")).to_pylist()
    assert len(table) == 2 * CANDIDATES
    raw = document["breakdown"]["raw"]
    assert raw["success"] == pytest.approx(np.mean([r["success"] for r in table]))
    assert raw["success_all6"] == pytest.approx(np.mean([r["success_all6"] for r in table]))
    assert raw["pen_mm"] == pytest.approx(1000 * np.mean([r["max_penetration_m"] for r in table]), rel=1e-6)
    poses = np.array([r["hand_pose"] for r in table], np.float64)
    entropy = joint_angle_entropy(poses[:, 9:], SHADOW.joint_lower, SHADOW.joint_upper)
    assert raw["h_mean"] == pytest.approx(entropy.mean_nats) and raw["h_std_bits"] == pytest.approx(entropy.std_bits)
    values = {r["grasp_id"]: q1(np.array([r["hand_pose"]]), np.array(r["points"]), np.array(r["normals"]), hand=SHADOW)[0] for r in table}
    assert raw["q1"] == pytest.approx(np.mean(list(values.values())))
    # The disc row: the KEEP best-scored candidates of each object, by the disc_score column.
    kept = []
    for object_id in {r["object_id"] for r in table}:
        rows = sorted((r for r in table if r["object_id"] == object_id), key=lambda r: -r["disc_score"])
        kept += rows[:KEEP]
    disc = document["breakdown"]["disc"]
    assert disc["success"] == pytest.approx(np.mean([r["success"] for r in kept]))
    assert disc["q1"] == pytest.approx(np.mean([values[r["grasp_id"]] for r in kept]))


def test_a_rerun_labels_nothing_and_writes_the_same_report(evaluated):
    root, _, document = evaluated
    shards = {p: p.read_bytes() for p in (root / "evals" / "small" / "rounds").rglob("*.parquet")}
    again = run_cli("eval", "--root", str(root), *_args(root.parent / "meshes"))
    assert "nothing new" in again.stderr
    assert {p: p.read_bytes() for p in (root / "evals" / "small" / "rounds").rglob("*.parquet")} == shards
    assert json.loads((root / "reports" / "eval-small" / "eval.json").read_text()) == document


def test_raw_variant_turns_test_time_adaptation_off_and_keeps_the_rest():
    from orchestration.evaluate import default_keep, raw_variant

    assert raw_variant("ugg", {"tta_steps": 100}) == "ugg:,tta_steps=0"
    assert raw_variant("ugg:/ckpt,sampler=ddpm,tta_steps=50", {"tta_steps": 50}) == "ugg:/ckpt,sampler=ddpm,tta_steps=0"
    assert raw_variant("ugg:/ckpt", {"tta_steps": 0}) is None
    assert raw_variant("seed:iterations=30", {"iterations": 30}) is None
    assert default_keep(40) == 30 and default_keep(4) == 3 and default_keep(1) == 1


BAD = [
    (["--objects", "builtin:1", "--root", "{root}"], "--generator"),
    (["--generator", "seed", "--objects", "builtin:1", "--root", "{root}", "--keep", "3"], "--keep"),
    (["--generator", "seed", "--objects", "builtin:1", "--root", "{root}", "--disc", "default", "--keep", "50"], "--keep"),
    (["--generator", "seed", "--objects", "builtin:1", "--root", "{root}", "--name", "../up"], "--name"),
    (["--generator", "nosuch", "--objects", "builtin:1", "--root", "{root}"], "--generator"),
    (["--generator", "seed", "--objects", "/nonexistent/meshes", "--root", "{root}"], "--objects"),
    (["--generator", "seed", "--objects", "builtin:1", "--root", "{root}", "--candidates-per-object", "0"],
     "--candidates-per-object"),
    (["--generator", "seed", "--objects", "builtin:1", "--root", "{root}", "--disc", "{root}"], "--disc"),
]


@pytest.mark.parametrize("args, named", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_is_one_error_line_and_exit_2(args, named, tmp_path: Path):
    result = run_cli("eval", *[a.format(root=tmp_path) for a in args], check=False, timeout=120)
    lines = result.stderr.splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and lines[0].startswith("error: ") and named in lines[0], result.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def tiny_ugg(tmp_path_factory):
    """A UGG checkpoint trained for 4 steps per stage (the networks' contract, not their quality)."""
    import dataclasses

    from tests.gen.fixtures import box_with_grasps, repeating_batches
    from ugg.gen.training import TrainConfig, train_diffusion, train_hand_vae, train_object_vae

    obj, poses, anchors = box_with_grasps(8)
    obj = dataclasses.replace(obj, points=obj.points[:256].copy(), normals=obj.normals[:256].copy())
    batches = repeating_batches(obj, poses, anchors, 4)
    fast = dict(preset="tiny", learning_rate=1e-3, min_learning_rate=1e-5, log_every=1, steps=4, checkpoint_every=2)
    root = tmp_path_factory.mktemp("tiny-ugg")
    train_hand_vae(TrainConfig(**fast), batches, root / "hand")
    train_object_vae(TrainConfig(**fast), batches, root / "object")
    train_diffusion(TrainConfig(**fast), batches, root / "gen", hand_vae_dir=root / "hand", object_vae_dir=root / "object")
    return root / "gen"


def test_a_generator_with_test_time_adaptation_gets_raw_and_tta_rounds(evaluated, tiny_ugg):
    from orchestration.evaluate import EvalRequest, run_eval
    from orchestration.runner import InlineRunner
    from workers.dataset import Dataset

    root, _, _ = evaluated
    spec = f"ugg:{tiny_ugg},steps=2,tta_steps=2,batch_size=2"
    request = EvalRequest(root=str(root), generator=spec, objects=str(root.parent / "meshes" / "box.obj"),
                          candidates_per_object=2, scales=(0.1,),
                          name="tiny-ugg", shards=1)
    document = run_eval(request, runner=InlineRunner())
    assert set(document["breakdown"]) == {"raw", "tta"} and document["rounds"] == {"raw": 0, "tta": 1}
    assert document["breakdown"]["tta"]["candidates"] == document["breakdown"]["raw"]["candidates"] == 2
    dataset = Dataset.open(str(root / "evals" / "tiny-ugg"))
    steps = [{json.loads(p)["tta_steps"] for p in dataset.grasps([k], ["generator_params"]).column("generator_params").to_pylist()}
             for k in (0, 1)]
    assert steps == [{0}, {2}]
    config = json.loads((tiny_ugg / "config.json").read_text())
    assert document["generator"]["checkpoint_sha256"] == config["weights_sha256"]
    # The tiny checkpoint records no training objects: which objects are held out is unknown, not "all".
    assert document["held_out_objects"] is None and document["training_objects_recorded"] == {"generator": False}
