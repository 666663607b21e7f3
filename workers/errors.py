"""Quarantine: the ``errors`` table of inputs and work that failed, with the reason."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import pyarrow as pa

from schemas import ERRORS
from schemas.layout import ERRORS_DIR, ERRORS_PART
from workers.storage import Root


@dataclass(frozen=True)
class ErrorRecord:
    stage: str
    input: str
    reason: str
    object_id: str | None = None
    traceback_digest: str | None = None
    time: dt.datetime | None = None


def errors_table(records: list[ErrorRecord]) -> pa.Table:
    now = dt.datetime.now(dt.timezone.utc)
    return pa.Table.from_pydict(
        {
            "stage": [r.stage for r in records],
            "input": [r.input for r in records],
            "object_id": [r.object_id for r in records],
            "reason": [r.reason for r in records],
            "traceback_digest": [r.traceback_digest for r in records],
            "time": [r.time or now for r in records],
        },
        schema=ERRORS,
    )


def write_errors(root: Root, scope: str, records: list[ErrorRecord]) -> str | None:
    """Add the records as a new part of ``errors/<scope>/``, named by its content digest; returns its path."""
    import hashlib

    from workers.storage import parquet_bytes

    if not records:
        return None
    data = parquet_bytes(errors_table(records))
    part = ERRORS_PART.format(scope=scope, digest=hashlib.sha256(data).hexdigest()[:16])
    root.write_bytes_atomic(part, data)
    return part


def read_errors(root: Root, scope: str) -> pa.Table:
    from schemas import validate

    parts = root.list(ERRORS_DIR.format(scope=scope), ".parquet")
    if not parts:
        return ERRORS.empty_table()
    return pa.concat_tables([validate(root.read_table(p), "errors") for p in parts])


def write_shard_errors(root: Root, path: str, records: list[ErrorRecord]) -> None:
    """The quarantine of one shard under its deterministic name (``SHARD_ERRORS``): a redone shard replaces it.

    The shard's worker calls this just before writing the shard, so a shard
    that exists always has its quarantine beside it.
    """
    if records:
        root.write_table_atomic(path, errors_table(sorted(records, key=lambda r: (r.input, r.stage))))
    else:
        root.delete(path)
