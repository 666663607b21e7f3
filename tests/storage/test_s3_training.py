"""Training on an s3:// root (moto on loopback): a kill -9 resumes from the store to the uninterrupted
weights; ``--init-from`` takes a store URI with its hash checked; credentials in a URI stay out of files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.fs as pafs
import pytest

from tests.storage.test_s3_root import cli
from workers.storage import Root

pytestmark = pytest.mark.slow

TRAIN = ["--batch-size", "4", "--validation-fraction", "0.3", "--seed", "1"]


@pytest.fixture(scope="module")
def s3_labelled(s3, small_labelled_root) -> tuple[str, str]:
    """``(bucket, root URI)``: a copy of the small labelled root in the bucket."""
    bucket = s3.new_bucket()
    root = s3.uri(bucket, "data")
    target = Root.open(root)
    pafs.copy_files(str(small_labelled_root), target.base, source_filesystem=pafs.LocalFileSystem(),
                    destination_filesystem=target.fs)
    return bucket, root


def _read(uri: str, name: str) -> bytes:
    return Root.open(uri).read_bytes(name)


def test_a_killed_train_disc_on_s3_resumes_from_the_store_to_the_uninterrupted_weights(s3, s3_labelled, tmp_path):
    bucket, root = s3_labelled
    train = [*TRAIN, "--epochs", "8"]
    whole, killed = s3.uri(bucket, "out/whole"), s3.uri(bucket, "out/killed")
    cli(tmp_path, "train-disc", "--root", root, "--out", whole, *train)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    process = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "train-disc", "--root", root, "--out", killed, *train],
                               cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
    try:
        deadline = time.monotonic() + 600
        # The first epoch's train state is in the bucket (its config.json is uploaded last).
        while "out/killed/train-state/epoch-0001/config.json" not in s3.keys(bucket):
            assert time.monotonic() < deadline and process.poll() is None, "no first epoch in the bucket"
            time.sleep(0.2)
        os.killpg(process.pid, signal.SIGKILL)
    finally:
        process.wait(30)
    assert process.returncode == -signal.SIGKILL
    resumed = cli(tmp_path, "train-disc", "--root", root, "--out", killed, *train)
    assert "resuming after epoch" in resumed.stderr
    assert _read(killed, "model.safetensors") == _read(whole, "model.safetensors")
    starts = json.loads(_read(killed, "config.json"))["run_starts"]
    assert starts[0] == 0 and len(starts) == 2 and 1 <= starts[1] < 8
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_init_from_takes_a_store_uri_and_checks_its_hash(s3, s3_labelled, tmp_path):
    bucket, root = s3_labelled
    first = s3.uri(bucket, "warm/first")
    cli(tmp_path, "train-disc", "--root", root, "--out", first, *TRAIN, "--epochs", "1")
    warm = cli(tmp_path, "train-disc", "--root", root, "--out", s3.uri(bucket, "warm/second"), *TRAIN, "--epochs", "1",
               "--init-from", first)
    assert "warm start from" in warm.stderr
    document = json.loads(_read(s3.uri(bucket, "warm/second"), "config.json"))
    source = json.loads(_read(first, "config.json"))
    assert document["data_digests"]["init_from_weights_sha256"] == source["weights_sha256"]
    # The same folder with its weights changed is refused in one line, naming the hash.
    weights = bytearray(_read(first, "model.safetensors"))
    weights[-1] ^= 0xFF
    Root.open(first).write_bytes_atomic("model.safetensors", bytes(weights))
    refused = cli(tmp_path, "train-disc", "--root", root, "--out", s3.uri(bucket, "warm/third"), *TRAIN, "--epochs", "1",
                  "--init-from", first, check=False)
    assert refused.returncode == 2, refused.stderr
    last = refused.stderr.strip().splitlines()[-1]
    assert last.startswith("error: checkpoint s3://") and "does not match config.json" in last, refused.stderr
    assert sum(line.startswith("error:") for line in refused.stderr.splitlines()) == 1, refused.stderr
    assert "Traceback" not in refused.stderr


def test_credentials_in_the_uri_are_used_and_never_written(s3, s3_labelled, tmp_path, monkeypatch):
    bucket, root = s3_labelled
    key, secret = os.environ["AWS_ACCESS_KEY_ID"], os.environ["AWS_SECRET_ACCESS_KEY"]
    with_credentials = f"s3://{key}:{secret}@{bucket}/data?endpoint_override=127.0.0.1:{s3.port}&scheme=http"
    out = f"s3://{key}:{secret}@{bucket}/creds?endpoint_override=127.0.0.1:{s3.port}&scheme=http"
    # Only the URI carries them: the environment's are gone for this command.
    env = {k: v for k, v in os.environ.items() if k not in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY")}
    result = subprocess.run([sys.executable, "-m", "pipeline.cli", "train-disc", "--root", with_credentials, "--out", out,
                             *TRAIN, "--epochs", "1"], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                            env={**env, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    assert result.returncode == 0, result.stderr
    keys = [k for k in s3.keys(bucket) if k.startswith("creds/")]
    assert "creds/config.json" in keys and "creds/model.safetensors" in keys
    client = s3.client()
    for name in keys:
        body = client.get_object(Bucket=bucket, Key=name)["Body"].read()
        assert secret.encode() not in body and key.encode() not in body, name
    assert secret not in result.stdout + result.stderr
