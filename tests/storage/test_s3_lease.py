"""What a lease guarantees on an s3:// root, checked against a real S3 API server (moto on loopback).

The claim (``workers.lease``): with boto3 installed, taking a free lease is a create-if-absent PUT
(``If-None-Match: *``) and taking over a stale one is a compare-and-swap (``If-Match: <ETag>``), so of
drivers racing for a lease exactly one holds it, and a driver never overwrites a record it did not read.
"""

from __future__ import annotations

import json
import threading

import pytest

from workers.lease import Lease, LeaseHeld
from workers.storage import Root

STALE = {"owner": "elsewhere:1:gone", "taken_at": "2020-01-01T00:00:00+00:00", "expires_at": "2020-01-01T00:02:00+00:00"}


@pytest.fixture
def root(s3) -> Root:
    return Root.open(s3.uri(s3.new_bucket(), "r"))


def test_the_s3_root_has_conditional_writes(root):
    assert root.conditional_writes and not root.is_local


def test_create_exclusive_refuses_an_existing_name_even_when_the_existence_check_missed_it(root, monkeypatch):
    assert root.create_exclusive("a/_lease.json", b"first")
    # The window a check-then-write leaves: the check said "absent" although the file was written meanwhile.
    monkeypatch.setattr(Root, "exists", lambda self, relative: False)
    assert not root.create_exclusive("a/_lease.json", b"second")
    assert root.read_bytes("a/_lease.json") == b"first"


def test_replace_if_refuses_a_record_that_changed_since_it_was_read(root):
    root.write_bytes_atomic("b.json", b"one")
    data, tag = root.read_tagged("b.json")
    root.write_bytes_atomic("b.json", b"two")
    assert not root.replace_if("b.json", b"three", tag)
    assert root.read_bytes("b.json") == b"two"
    assert root.replace_if("b.json", b"three", root.read_tagged("b.json")[1])
    assert root.read_bytes("b.json") == b"three"


def _race(root: Root, path: str, drivers: int) -> tuple[list[Lease], list[str]]:
    start = threading.Barrier(drivers)
    won, refused = [], []

    def driver() -> None:
        lease = Lease(root, path, what="round 0", ttl_s=3600)
        start.wait()
        try:
            won.append(lease.acquire())
        except LeaseHeld as error:
            refused.append(str(error))

    threads = [threading.Thread(target=driver) for _ in range(drivers)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(60)
    return won, refused


@pytest.mark.parametrize("stale", [False, True], ids=["free", "stale"])
def test_of_drivers_racing_for_a_lease_exactly_one_holds_it(root, stale):
    path = "rounds/round-0000/_lease.json"
    if stale:
        root.write_bytes_atomic(path, json.dumps(STALE).encode())
    won, refused = _race(root, path, 6)
    try:
        assert len(won) == 1 and len(refused) == 5, refused
        assert json.loads(root.read_bytes(path))["owner"] == won[0].owner
        assert all("held by" in message or "contended" in message for message in refused)
    finally:
        for lease in won:
            lease.release()
    assert not root.exists(path)


def test_a_driver_whose_lease_was_taken_over_does_not_renew_over_the_new_holder(root):
    path = "loops/x/_lease.json"
    first = Lease(root, path, what="loop x", ttl_s=3600).acquire()
    try:
        assert first.renew_once()
        # A second driver that found the lease stale (say the first was paused) took it over.
        data, tag = root.read_tagged(path)
        successor = {"owner": "elsewhere:2:new", "taken_at": "2020-01-01T00:00:00+00:00",
                     "expires_at": "2999-01-01T00:00:00+00:00"}
        assert root.replace_if(path, json.dumps(successor).encode(), tag)
        assert not first.renew_once()
        assert json.loads(root.read_bytes(path))["owner"] == "elsewhere:2:new"
    finally:
        first.release()
    assert json.loads(root.read_bytes(path))["owner"] == "elsewhere:2:new"  # release leaves another's lease alone
