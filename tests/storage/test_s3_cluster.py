"""A round through ``ray job submit`` on a loopback Ray head with ROOT in a real S3 API server (moto).

The catalogue (with its CoACD parts) is copied into the bucket first, so the job's sample and simulate
workers must read the catalogue and the convex parts from the store: the driver's disk has none of it.
The job's rows equal those of the same round run inline on a local copy of the catalogue. And
``train-disc --address`` on Ray Train keeps its checkpoint, train state and Ray Train's own state in the bucket.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.fs as pafs
import pytest

from schemas import GRASPS_TIMING_COLUMNS
from tests.conftest import run_cli
from tests.orchestration.test_cluster import ROUND, loopback_cluster  # noqa: F401 (the head, a fixture)
from tests.s3server import S3_ENV
from workers.dataset import Dataset
from workers.storage import Root
from tests.ray_jobs import submit_until_agent_ready

pytestmark = pytest.mark.slow


def _rows(root: str) -> pa.Table:
    table = Dataset.open(root).grasps([0]).drop_columns(list(GRASPS_TIMING_COLUMNS))
    return table.replace_schema_metadata(None).sort_by("grasp_id")


def test_a_round_submitted_as_a_ray_job_reads_and_writes_the_bucket(s3, loopback_cluster, builtin8_root, tmp_path):  # noqa: F811
    local = tmp_path / "local"
    shutil.copytree(builtin8_root[0], local)
    run_cli("label", "--root", str(local), *ROUND, "--executor", "inline")

    bucket = s3.new_bucket()
    root = s3.uri(bucket, "r")
    target = Root.open(root)
    pafs.copy_files(str(builtin8_root[0]), target.base, source_filesystem=pafs.LocalFileSystem(),
                    destination_filesystem=target.fs)
    before = set(s3.keys(bucket))
    # Credentials reach the job and its workers as the cluster gives them: environment variables of the job.
    command = [
        str(Path(sys.executable).with_name("ray")), "job", "submit", "--address", loopback_cluster["dashboard"],
        "--runtime-env-json", json.dumps({"env_vars": S3_ENV}), "--",
        sys.executable, "-m", "pipeline.cli", "--quiet", "label", "--root", root, *ROUND,
    ]
    submit = submit_until_agent_ready(command, loopback_cluster["env"])
    assert submit.returncode == 0, submit.stdout + submit.stderr
    assert "succeeded" in submit.stdout + submit.stderr

    written = sorted(set(s3.keys(bucket)) - before)
    assert "r/rounds/round-0000/_manifest.json" in written
    assert [k for k in written if k.startswith("r/rounds/round-0000/part-")] == [
        f"r/rounds/round-0000/part-0000-shard-{s:05d}-of-00002.parquet" for s in range(2)]
    assert not [k for k in written if k.startswith(("r/cache/", "r/objects/"))], "the catalogue was rebuilt"
    assert _rows(root).equals(_rows(str(local)))


def test_train_disc_on_ray_train_keeps_its_checkpoint_and_ray_state_in_the_bucket(s3, loopback_cluster,  # noqa: F811
                                                                                   small_labelled_root, tmp_path):
    # The head was started after the S3 server (the fixtures' order): its nodes have the credentials in their
    # environment, as a cluster's pods would.
    bucket = s3.new_bucket()
    root = s3.uri(bucket, "data")
    target = Root.open(root)
    pafs.copy_files(str(small_labelled_root), target.base, source_filesystem=pafs.LocalFileSystem(),
                    destination_filesystem=target.fs)
    out = s3.uri(bucket, "disc")
    trained = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "train-disc", "--root", root, "--out", out, "--epochs", "2",
         "--batch-size", "4", "--validation-fraction", "0.3", "--address", loopback_cluster["address"]],
        cwd=tmp_path, capture_output=True, text=True, timeout=900, env=loopback_cluster["env"])
    assert trained.returncode == 0, trained.stdout + trained.stderr
    keys = s3.keys(bucket)
    for name in ("model.safetensors", "config.json", "metrics.json", "train-state/epoch-0002/config.json"):
        assert f"disc/{name}" in keys, name
    assert [k for k in keys if k.startswith("disc/ray-train/")], "Ray Train's own state is not in the store"
    assert list(tmp_path.iterdir()) == []
