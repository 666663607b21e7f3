"""Local files written whole or not at all, and their sha256: the one writer and the one digest.

``workers.storage.Root`` writes a local root through :func:`atomic_write_bytes` too, so a checkpoint,
a report and a manifest are made the same way: a temporary name in the same folder, fsynced, renamed.
"""

from __future__ import annotations

import hashlib
import os
import uuid
from pathlib import Path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder, fsynced, then renamed:
    a reader sees the old file or the new one, never a part; a crash leaves at most a ``.NAME.tmp-*``."""
    path = Path(path)
    temporary = path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        with open(temporary, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


def file_sha256(path: str | os.PathLike) -> str:
    """Hex sha256 of the file at ``path``, read in blocks (``hashlib.file_digest``)."""
    with open(path, "rb") as handle:
        return hashlib.file_digest(handle, "sha256").hexdigest()
