"""Writing dataset versions (``versions/vNNNN.json``, ``schemas.dataset_version``).

Only the holder of the root's refresh lease (``schemas.layout.REFRESH_LEASE``)
writes versions: ``refresh`` and ``dataset compact`` take it. The next number
is one past the highest on disk, and the file is created with
``Root.create_exclusive``, so even a writer that ignored the lease could not
overwrite a version, only fail to create it.
"""

from __future__ import annotations

import datetime as dt

from schemas.dataset_version import DatasetVersion, FileRecord, SourceRecord
from schemas.layout import OBJECTS_DIR, VERSION
from workers.dataset import Dataset
from workers.storage import Root


def _sha256_and_size(root: Root, path: str) -> tuple[str, int]:
    return root.sha256(path), root.fs.get_file_info(root.path(path)).size


def current_state(dataset: Dataset, previous: DatasetVersion | None = None) -> tuple[list[FileRecord], list[FileRecord]]:
    """``(shards, catalogue)``: the files that hold the root's rows now.

    Shard checksums come from the round manifests (the engine verified
    them); catalogue parts are named by their digest and are hashed here,
    except those ``previous`` already lists under the same name.
    """
    import pyarrow.parquet as pq

    shards = []
    for k in dataset.rounds():
        for path, rows, sha in dataset.manifest(k).files():
            size = dataset.root.fs.get_file_info(dataset.root.path(path)).size
            shards.append(FileRecord(path=path, rows=rows, sha256=sha, bytes=size, round=k))
    known = {c.path: c for c in previous.catalogue} if previous is not None else {}
    catalogue = []
    for path in dataset.root.list(OBJECTS_DIR, suffix=".parquet"):
        if path in known:
            catalogue.append(known[path])
            continue
        sha, size = _sha256_and_size(dataset.root, path)
        with dataset.root.fs.open_input_file(dataset.root.path(path)) as handle:
            rows = pq.ParquetFile(handle).metadata.num_rows
        catalogue.append(FileRecord(path=path, rows=rows, sha256=sha, bytes=size))
    return shards, catalogue


def state_paths(dataset: Dataset) -> set[tuple[str, str | None]]:
    """``(path, sha256 or None)`` of the current files without hashing anything (catalogue parts are
    named by their digest): enough to tell whether the newest version still describes the root."""
    paths: set[tuple[str, str | None]] = set()
    for k in dataset.rounds():
        paths |= {(path, sha) for path, _, sha in dataset.manifest(k).files()}
    return paths | {(path, None) for path in dataset.root.list(OBJECTS_DIR, suffix=".parquet")}


def describes(version: DatasetVersion | None, dataset: Dataset) -> bool:
    """Whether ``version`` lists exactly the root's current shards and catalogue parts."""
    if version is None:
        return False
    pinned = {(s.path, s.sha256) for s in version.shards} | {(c.path, None) for c in version.catalogue}
    return pinned == state_paths(dataset)


def write_version(
    dataset: Dataset,
    *,
    changed: dict,
    generator: str | None,
    backend: str | None,
    protocol: str | None,
    sources: dict[str, SourceRecord] | None = None,
) -> DatasetVersion | None:
    """Write the next version describing the root now; ``None`` when it would equal the newest one."""
    parent = dataset.latest_version()
    shards, catalogue = current_state(dataset, parent)
    merged_sources = dict(parent.sources) if parent is not None else {}
    merged_sources.update(sources or {})
    number = (parent.version + 1) if parent is not None else 1
    version = DatasetVersion(
        version=number, parent=None if parent is None else parent.version,
        created_at=dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        shards=shards, catalogue=catalogue, generator=generator, backend=backend, protocol=protocol,
        sources=merged_sources, changed=changed,
    )
    if version.same_content(parent):
        return None
    while not dataset.root.create_exclusive(VERSION.format(version=version.version), version.to_json().encode()):
        # Only a writer that skipped the lease can get here; never overwrite what it wrote.
        version.version += 1
    return version
