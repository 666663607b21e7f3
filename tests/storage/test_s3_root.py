"""Every command on a root in a real S3 API server (moto on loopback), nothing on the local disk.

One module-scoped sequence, as a user on a cluster would run it: ``label`` (and its no-op rerun),
``train-disc``, ``train-gen`` (tiny), a one-round ``loop``, ``eval`` (its discriminator given as a
store URI), ``report`` (likewise), ``refresh`` with a new object, ``dataset compact`` and
``dataset info``, each in a subprocess whose working directory is an empty folder. The tests then
list the bucket: every file each command promises is there, the working directory is still empty,
no folder named after the bucket appeared anywhere, and no file holds a credential.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.s3server import S3_ENV

pytestmark = pytest.mark.slow

ROUND = ["--scales", "0.1", "--candidates-per-object", "8", "--generator", "seed:iterations=150,batch_size=8",
         "--shards", "2", "--executor", "inline"]


def _meshes(folder: Path, names: tuple[str, ...]) -> Path:
    import trimesh

    folder.mkdir(parents=True)
    shapes = {"box": lambda: trimesh.creation.box(extents=(1.0, 0.7, 0.5)),
              "can": lambda: trimesh.creation.cylinder(radius=0.4, height=1.0),
              "ball": lambda: trimesh.creation.icosphere(subdivisions=2),
              "pill": lambda: trimesh.creation.capsule(radius=0.3, height=0.8)}
    for name in names:
        shapes[name]().export(folder / f"{name}.obj")
    return folder


def cli(cwd: Path, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    result = subprocess.run([sys.executable, "-m", "pipeline.cli", *args], cwd=cwd, capture_output=True, text=True,
                            timeout=900, env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    if check and result.returncode != 0:
        raise AssertionError(f"ugg-pipeline {' '.join(args)} exited {result.returncode}\n{result.stdout}\n{result.stderr}")
    return result


@pytest.fixture(scope="module")
def sequence(s3, tmp_path_factory):
    base = tmp_path_factory.mktemp("s3-sequence")
    meshes = _meshes(base / "meshes", ("box", "can", "ball"))
    incoming = _meshes(base / "incoming", ("pill",))
    work = base / "work"
    work.mkdir()
    bucket = s3.new_bucket()
    root = s3.uri(bucket, "r")
    out = {"root": root, "bucket": bucket, "work": work, "base": base}
    out["label"] = cli(work, "label", "--root", root, "--objects", str(meshes), *ROUND)
    out["rerun"] = cli(work, "label", "--root", root, "--objects", str(meshes), *ROUND)
    out["train-disc"] = cli(work, "train-disc", "--root", root, "--epochs", "2", "--batch-size", "4",
                            "--validation-fraction", "0.3")
    out["train-gen"] = cli(work, "train-gen", "--root", root, "--preset", "tiny", "--steps", "4", "--batch-size", "2",
                           "--validation-fraction", "0.01")
    out["loop"] = cli(work, "loop", "--root", root, "--objects", str(meshes), "--rounds", "1", "--name", "s3",
                      "--preset", "tiny", "--generator", "seed:iterations=150,batch_size=8", "--scales", "0.1",
                      "--candidates-per-object", "8", "--shards", "2", "--disc-epochs", "1", "--gen-steps", "2",
                      "--gen-batch-size", "2", "--executor", "inline")
    disc = s3.uri(bucket, "r/loops/s3/round-0001/disc")
    out["disc"] = disc
    out["eval"] = cli(work, "eval", "--root", root, "--name", "s3eval", "--generator", "seed:iterations=30,batch_size=4",
                      "--objects", str(meshes), "--scales", "0.1", "--candidates-per-object", "4", "--disc", disc,
                      "--keep", "2", "--shards", "2", "--executor", "inline")
    out["report"] = cli(work, "report", "--root", root, "--round", "0", "--disc", disc)
    out["refresh"] = cli(work, "refresh", "--root", root, "--objects", str(incoming), "--generator", "seed:iterations=10",
                         "--scales", "0.1", "--candidates-per-object", "2", "--executor", "inline")
    out["compact"] = cli(work, "dataset", "compact", "--root", root, "--target-rows", "1000")
    out["info"] = cli(work, "dataset", "info", "--root", root, "--json")
    out["keys"] = [key[len("r/"):] for key in s3.keys(bucket) if key.startswith("r/")]
    return out


def _matching(keys: list[str], prefix: str, suffix: str = "") -> list[str]:
    return [key for key in keys if key.startswith(prefix) and key.endswith(suffix)]


def test_every_command_writes_into_the_bucket(sequence):
    keys = sequence["keys"]
    assert "nothing to do" in sequence["rerun"].stderr
    assert _matching(keys, "objects/objects-", ".parquet") and _matching(keys, "cache/coacd/", ".npz")
    for round_index in (0, 1, 2):  # label, the loop's round, refresh's round
        assert f"rounds/round-{round_index:04d}/_manifest.json" in keys
        assert _matching(keys, f"rounds/round-{round_index:04d}/part-", ".parquet")
    for kind in ("disc", "gen"):
        folders = {key.split("/")[2] for key in _matching(keys, f"checkpoints/{kind}/", "/model.safetensors")}
        assert folders, f"no {kind} checkpoint in the bucket"
        for folder in folders:
            assert f"checkpoints/{kind}/{folder}/config.json" in keys
    assert _matching(keys, "checkpoints/disc/", "train-state/epoch-0002/model.safetensors")
    assert _matching(keys, "checkpoints/gen/", "stages/diffusion/model.safetensors")
    for name in ("_loop.json", "report.html", "round-0001/report.html", "round-0001/summary.json",
                 "round-0001/disc/model.safetensors", "round-0001/disc/config.json",
                 "round-0001/gen/model.safetensors", "round-0001/gen/config.json"):
        assert f"loops/s3/{name}" in keys, name
    evals = {key.split("/")[1] for key in _matching(keys, "evals/")}
    assert len(evals) == 1
    assert _matching(keys, f"evals/{evals.pop()}/rounds/round-0000/part-", ".parquet")
    reports = {key.split("/")[1] for key in _matching(keys, "reports/eval-")}
    assert len(reports) == 1
    for kind in ("json", "md", "png", "html"):
        assert f"reports/{next(iter(reports))}/eval.{kind}" in keys
    assert "reports/round-0000.html" in keys
    assert _matching(keys, "versions/v", ".json")
    assert _matching(keys, "rounds/round-0000/compact-", ".parquet")
    assert not [key for key in keys if "_lease" in key or ".lease" in key], "a lease was left behind"
    info = json.loads(sequence["info"].stdout)
    assert info["rows"] > 0


def test_nothing_lands_on_the_local_disk(sequence):
    work, base, bucket = sequence["work"], sequence["base"], sequence["bucket"]
    assert list(work.iterdir()) == []
    assert sorted(p.name for p in base.iterdir()) == ["incoming", "meshes", "work"]
    assert not list(Path.cwd().glob(f"{bucket}*")) and not list(base.rglob(f"{bucket}*"))


def test_no_credential_is_written_into_the_bucket(sequence, s3):
    client = s3.client()
    secrets = (S3_ENV["AWS_ACCESS_KEY_ID"].encode(), S3_ENV["AWS_SECRET_ACCESS_KEY"].encode())
    for key in s3.keys(sequence["bucket"]):
        if key.endswith((".json", ".html", ".md")):
            body = client.get_object(Bucket=sequence["bucket"], Key=key)["Body"].read()
            assert not any(secret in body for secret in secrets), key


def test_reports_read_the_discriminator_from_the_store(sequence, s3):
    page = s3.client().get_object(Bucket=sequence["bucket"], Key="r/reports/round-0000.html")["Body"].read().decode()
    assert "AUC" in page or "auc" in page
    assert "ugg-test-secret-key" not in page
