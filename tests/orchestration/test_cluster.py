"""The cluster path for real: a separate Ray head on loopback, `--address` and `ray job submit`.

The head is started with ``ray start --head --block`` in its own process group
and stopped by that group id, so the test never touches other Ray instances on
the machine. ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` keeps every process on
127.0.0.1 (DESIGN §6).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from schemas import GRASPS_TIMING_COLUMNS
from tests.conftest import run_cli
from tests.ray_jobs import submit_until_agent_ready

pytestmark = pytest.mark.slow

LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
ROUND = ["--objects", "builtin:2", "--scales", "0.1", "--candidates-per-object", "4", "--generator", "seed:iterations=30", "--shards", "2"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def loopback_cluster():
    ray_bin = Path(sys.executable).with_name("ray")
    temp_dir = tempfile.mkdtemp(prefix="ugg-ray-", dir="/tmp")  # short: Ray's socket paths have a length limit
    # Every port the head listens on is a free one: Ray's defaults (the dashboard agent's 52365) are
    # taken by any other Ray on the machine, and a job submitted to an agent that could not bind
    # is refused with "No available agent" until the deadline below.
    gcs, dashboard, client, agent = _free_port(), _free_port(), _free_port(), _free_port()
    env = {**os.environ, **LOOPBACK_ENV, "PATH": f"{ray_bin.parent}{os.pathsep}{os.environ['PATH']}"}
    head = subprocess.Popen(
        [
            str(ray_bin), "start", "--head", "--block", "--node-ip-address", "127.0.0.1", "--port", str(gcs),
            "--num-cpus", "2", "--temp-dir", temp_dir, "--include-dashboard", "true", "--dashboard-host", "127.0.0.1",
            "--dashboard-port", str(dashboard), "--ray-client-server-port", str(client),
            "--dashboard-agent-listen-port", str(agent), "--disable-usage-stats",
        ],
        env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    dashboard_url = f"http://127.0.0.1:{dashboard}"
    deadline = time.monotonic() + 120
    while True:
        try:
            urllib.request.urlopen(f"{dashboard_url}/api/version", timeout=2)
            break
        except urllib.error.HTTPError:
            break  # it answers (Ray's token auth refuses anonymous requests): the head is up
        except OSError as error:
            if time.monotonic() > deadline or head.poll() is not None:
                os.killpg(head.pid, signal.SIGKILL)
                raise AssertionError("the Ray head did not come up on loopback") from error
            time.sleep(1)
    try:
        yield {"address": f"127.0.0.1:{gcs}", "dashboard": dashboard_url, "env": env}
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        try:
            # `ray start --block` took the whole 30 s it was once given to exit on SIGTERM; nothing of the
            # head is needed after the test, so a short grace and then SIGKILL of its group.
            head.wait(5)
        except subprocess.TimeoutExpired:
            pass
        try:
            os.killpg(head.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        shutil.rmtree(temp_dir, ignore_errors=True)


def _rows(root: Path) -> pa.Table:
    paths = sorted((root / "rounds" / "round-0000").glob("part-*.parquet"))
    assert len(paths) == 2
    table = pa.concat_tables([pq.read_table(p).drop_columns(list(GRASPS_TIMING_COLUMNS)) for p in paths])
    return table.replace_schema_metadata(None).sort_by("grasp_id")


def test_address_and_job_submit_give_the_local_rows(loopback_cluster, builtin8_root, tmp_path):
    roots = {}
    for name in ("local", "address", "job"):
        roots[name] = tmp_path / name
        shutil.copytree(builtin8_root[0], roots[name])

    run_cli("label", "--root", str(roots["local"]), *ROUND, "--executor", "inline")
    attached = run_cli(
        "label", "--root", str(roots["address"]), *ROUND, "--address", loopback_cluster["address"], "--verbose",
        env=loopback_cluster["env"],
    )
    assert f"Ray cluster {loopback_cluster['address']}" in attached.stderr

    command = [
        str(Path(sys.executable).with_name("ray")), "job", "submit", "--address", loopback_cluster["dashboard"], "--",
        sys.executable, "-m", "pipeline.cli", "--quiet", "label", "--root", str(roots["job"]), *ROUND,
    ]
    # The dashboard answers before its job agent is up; Ray then refuses with
    submit = submit_until_agent_ready(command, loopback_cluster["env"])
    assert submit.returncode == 0, submit.stdout + submit.stderr
    assert "succeeded" in submit.stdout + submit.stderr

    local = _rows(roots["local"])
    assert _rows(roots["address"]).equals(local)
    assert _rows(roots["job"]).equals(local)
