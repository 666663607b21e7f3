"""The lease that keeps a second driver out of a round, and lets a killed one's successor in."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from workers.lease import Lease, LeaseHeld
from workers.storage import Root


def test_a_held_lease_refuses_a_second_holder_in_one_line_and_release_frees_it(tmp_path):
    root = Root.open(tmp_path)
    with Lease(root, "rounds/round-0000/_lease.json", what="round 0"):
        with pytest.raises(LeaseHeld) as refused:
            Lease(root, "rounds/round-0000/_lease.json", what="round 0").acquire()
        message = str(refused.value)
        assert "round 0" in message and "held by" in message and "\n" not in message
    assert not root.exists("rounds/round-0000/_lease.json")
    Lease(root, "rounds/round-0000/_lease.json", what="round 0").acquire().release()


def test_the_lease_of_a_dead_process_on_this_host_is_taken_over_at_once(tmp_path):
    root = Root.open(tmp_path)
    child = subprocess.run(
        [sys.executable, "-c", "from workers.lease import Lease; from workers.storage import Root; import sys;"
         "Lease(Root.open(sys.argv[1]), 'x/_lease.json', what='x', ttl_s=3600).acquire()", str(tmp_path)],
        check=True,
    )
    assert child.returncode == 0 and root.exists("x/_lease.json")  # the child died holding it
    with Lease(root, "x/_lease.json", what="x") as lease:
        assert json.loads(root.read_bytes("x/_lease.json"))["owner"] == lease.owner


def test_an_expired_lease_of_another_host_is_taken_over_and_a_live_one_is_not(tmp_path):
    root = Root.open(tmp_path)
    root.write_bytes_atomic("y/_lease.json", json.dumps(
        {"owner": "elsewhere:1:abc", "taken_at": "2020-01-01T00:00:00+00:00", "expires_at": "2020-01-01T00:02:00+00:00"}
    ).encode())
    Lease(root, "y/_lease.json", what="y").acquire().release()
    root.write_bytes_atomic("y/_lease.json", json.dumps(
        {"owner": "elsewhere:1:abc", "taken_at": "2020-01-01T00:00:00+00:00", "expires_at": "2999-01-01T00:00:00+00:00"}
    ).encode())
    with pytest.raises(LeaseHeld, match="elsewhere:1:abc"):
        Lease(root, "y/_lease.json", what="y").acquire()


@pytest.mark.parametrize("content", [b"{\"owner\": \"torn", b"", b"[1, 2]", b"\x00\xff"])
def test_a_corrupt_lease_file_is_taken_over_as_stale_without_failing(tmp_path, content):
    root = Root.open(tmp_path)
    root.write_bytes_atomic("z/_lease.json", content)
    Lease(root, "z/_lease.json", what="z").check_free()
    with Lease(root, "z/_lease.json", what="z") as lease:
        assert json.loads(root.read_bytes("z/_lease.json"))["owner"] == lease.owner
    # Released, and the corrupt file moved aside during the take-over is gone too.
    assert sorted(path.name for path in (tmp_path / "z").iterdir()) == []
