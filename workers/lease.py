"""A lease on a name in a dataset root: one driver of a round (or one refresh of a root) at a time.

The lease file holds its owner (host, pid, a random tag), when it was taken
and when it expires. The holder renews it from a background thread; a driver
that is killed stops renewing, so its lease expires after ``ttl_s`` and the
next run takes it over. On the same host a lease whose process is gone is
taken over at once.

What it guarantees depends on the root (``Root.conditional_writes``):

* a local root, and an ``s3://`` root with boto3 installed (S3, MinIO, moto:
  any S3 API with conditional writes): taking a free lease is one
  create-if-absent (``If-None-Match: *`` on S3), taking over a stale one and
  every renewal are compare-and-swap on the record read (``If-Match: <ETag>``),
  so of two drivers started at once exactly one holds the lease, and a driver
  whose lease was taken over stops renewing rather than overwriting the new
  holder's record;
* any other store (``gs://``, an S3 API without conditional writes, or no
  boto3): write-then-read-back, which makes two simultaneous starts unlikely
  to both win but cannot rule it out; one driver per root is then the user's
  duty.

Neither can stop a driver that lost its lease while paused (e.g. a stopped
VM) from finishing a write it had begun: leases order drivers, the write
rules (content-named files, manifests written last) keep such a late write
harmless.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import socket
import threading
import uuid
from dataclasses import dataclass, field

from workers.storage import Root


class LeaseHeld(RuntimeError):
    """Another live process holds the lease; the message says who and until when."""


def _now() -> dt.datetime:
    return dt.datetime.now(dt.timezone.utc)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


#: What an unreadable lease file stands for: a holder that cannot be alive, expired long ago.
_CORRUPT = {"owner": "unknown:0:corrupt", "expires_at": "1970-01-01T00:00:00+00:00"}


@dataclass
class Lease:
    """``with Lease(root, path, what="round 3"):`` holds ``path`` for the duration of the block."""

    root: Root
    path: str
    what: str
    ttl_s: float = 120.0
    owner: str = field(default_factory=lambda: f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}")
    _stop: threading.Event = field(default_factory=threading.Event, repr=False)
    _thread: threading.Thread | None = field(default=None, repr=False)

    def _record(self) -> bytes:
        now = _now()
        return (json.dumps({
            "owner": self.owner, "taken_at": now.isoformat(timespec="seconds"),
            "expires_at": (now + dt.timedelta(seconds=self.ttl_s)).isoformat(timespec="seconds"),
        }) + "\n").encode()

    def _current(self) -> dict | None:
        try:
            return self._parse(self.root.read_bytes(self.path))
        except FileNotFoundError:
            return None
        except OSError:
            return dict(_CORRUPT)

    def _stale(self, record: dict) -> bool:
        host, _, rest = str(record.get("owner", "")).partition(":")
        pid = rest.partition(":")[0]
        if host == socket.gethostname() and pid.isdigit() and not _pid_alive(int(pid)):
            return True
        try:
            return dt.datetime.fromisoformat(record["expires_at"]) < _now()
        except (KeyError, ValueError):
            return True

    def check_free(self) -> None:
        """Raise ``LeaseHeld`` if a live holder has the lease now (a cheap early refusal; ``acquire`` decides)."""
        held = self._current()
        if held is not None and not self._stale(held):
            raise LeaseHeld(self._held_message(held))

    def _held_message(self, held: dict) -> str:
        return (
            f"{self.what} in {self.root.public_uri} is held by {held.get('owner')} "
            f"(lease until {held.get('expires_at')}); wait for it to finish, or for the lease to expire"
        )

    def acquire(self) -> Lease:
        conditional = self.root.conditional_writes
        for _ in range(3):
            if self.root.create_exclusive(self.path, self._record()):
                if conditional or (self._current() or {}).get("owner") == self.owner:
                    self._start_renewing()
                    return self
                continue
            if conditional and not self.root.is_local:
                tagged = self.root.read_tagged(self.path)
                if tagged is None:
                    continue
                held = self._parse(tagged[0])
                if not self._stale(held):
                    raise LeaseHeld(self._held_message(held))
                # Compare-and-swap on the stale record read: of two drivers taking it over, one wins.
                if self.root.replace_if(self.path, self._record(), tagged[1]):
                    self._start_renewing()
                    return self
                continue
            held = self._current()
            if held is None:
                continue
            if not self._stale(held):
                raise LeaseHeld(self._held_message(held))
            self._take_over(held)
        raise LeaseHeld(f"{self.what} in {self.root.public_uri}: could not take the lease {self.path} (contended)")

    @staticmethod
    def _parse(data: bytes) -> dict:
        """A lease record; anything that is not one (a torn write, other bytes) reads as ``_CORRUPT``, a
        stale record, so every reader of the file treats it alike and none fails on it."""
        try:
            record = json.loads(data)
        except ValueError:
            return dict(_CORRUPT)
        return record if isinstance(record, dict) else dict(_CORRUPT)

    def _take_over(self, stale: dict) -> None:
        """Move a stale lease aside, unless it changed meanwhile (then put it back)."""
        tomb = f"{self.path}.stale-{uuid.uuid4().hex[:8]}"
        try:
            self.root.fs.move(self.root.path(self.path), self.root.path(tomb))
        except OSError:
            return
        moved = self._parse(self.root.read_bytes(tomb))
        if moved.get("owner") != stale.get("owner"):
            self.root.create_exclusive(self.path, self.root.read_bytes(tomb))
        self.root.delete(tomb)

    def renew_once(self) -> bool:
        """Extend the lease if this holder still has it; ``False`` (nothing written) if another took it over.

        With conditional writes it is a compare-and-swap on the record just read, so a holder that lost the
        lease between the read and the write does not overwrite the new holder's record."""
        if self.root.conditional_writes and not self.root.is_local:
            tagged = self.root.read_tagged(self.path)
            if tagged is None or self._parse(tagged[0]).get("owner") != self.owner:
                return False
            return self.root.replace_if(self.path, self._record(), tagged[1])
        if (self._current() or {}).get("owner") != self.owner:
            return False
        self.root.write_bytes_atomic(self.path, self._record())
        return True

    def _start_renewing(self) -> None:
        def renew() -> None:
            while not self._stop.wait(self.ttl_s / 4):
                self.renew_once()

        self._thread = threading.Thread(target=renew, name=f"lease {self.path}", daemon=True)
        self._thread.start()

    def release(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if (self._current() or {}).get("owner") == self.owner:
            self.root.delete(self.path)

    def __enter__(self) -> Lease:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
