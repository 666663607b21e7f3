"""``dataset compact``: merge the small shards of finished rounds, as a new dataset version.

Under the root's refresh lease and each round's lease, the written shards of
a complete round that no compacted shard covers yet and that hold fewer than
``target_rows`` rows are concatenated in manifest order into shards of about
``target_rows`` rows (``rounds/round-KKKK/compact-<digest>.parquet``, named by
their bytes). Rows are not changed, reordered within a shard or dropped; the
compacted shard's metadata says which ``part/shard`` files it covers. The
manifest records each compacted shard (``RoundManifest.compacted``), so the
round engine never relabels what a compacted shard stands for, and the
dataset reader reads the compacted shard instead of those it covers.

The covered shards stay on disk, so readers pinned to older versions keep
working, until ``prune`` deletes them.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

from schemas.layout import COMPACT_SHARD, REFRESH_LEASE, ROUND_LEASE
from schemas.manifest import CompactedRecord
from workers.storage import Root, parquet_bytes

#: Metadata key of a compacted shard: JSON list of the ``[part, shard]`` it covers.
COVERS_KEY = b"ugg.compacted_from"


@dataclass
class CompactReport:
    rounds: list[int] = field(default_factory=list)
    shards_in: int = 0
    shards_out: int = 0
    rows: int = 0
    pruned: int = 0
    version: int | None = None

    def line(self) -> str:
        if not self.shards_in and not self.pruned:
            return "nothing to compact: every finished round's shards are compacted or large enough"
        version = f"version v{self.version:04d}" if self.version else "no new version"
        pruned = f"; pruned {self.pruned} compacted-away shard(s)" if self.pruned else ""
        return (f"compacted {self.shards_in} shards ({self.rows} rows) of rounds {self.rounds} into "
                f"{self.shards_out}; {version}{pruned}")


def _groups(records: list[tuple[int, int, object]], target_rows: int) -> list[list[tuple[int, int, object]]]:
    """Consecutive runs of small shards of about ``target_rows`` rows; a run of one shard is left as it is."""
    groups, current, rows = [], [], 0
    for entry in records:
        current.append(entry)
        rows += entry[2].rows
        if rows >= target_rows:
            groups.append(current)
            current, rows = [], 0
    if current:
        groups.append(current)
    return [g for g in groups if len(g) > 1]


def compact(root_uri: str, *, target_rows: int = 100_000, prune: bool = False) -> CompactReport:
    """Compact every finished round of ``root_uri`` (module docstring); returns what was done."""
    import pyarrow as pa

    from orchestration.rounds import read_manifest, write_manifest
    from orchestration.versions import write_version
    from workers.dataset import Dataset
    from workers.lease import Lease

    root = Root.open(root_uri)
    report = CompactReport()
    with Lease(root, REFRESH_LEASE, what="refresh or compaction"):
        for k in Dataset(root).rounds():
            with Lease(root, ROUND_LEASE.format(round=k), what=f"round {k}"):
                manifest = read_manifest(root, k)
                if manifest is None or manifest.status != "complete":
                    continue
                covered = manifest.covered()
                small = [(p, s, r) for p, s, r in manifest.shard_records() if (p, s) not in covered and r.rows < target_rows]
                groups = _groups(small, target_rows)
                for group in groups:
                    tables = [root.read_table(r.path) for _, _, r in group]
                    covers = [[p, s] for p, s, _ in group]
                    metadata = {**(tables[0].schema.metadata or {}), COVERS_KEY: json.dumps(covers).encode()}
                    metadata.pop(b"ugg.shard", None)
                    # Shards of schema 1.0 lack the hand columns: promoted, they read as null (ShadowHand rows).
                    table = pa.concat_tables(tables, promote_options="default").replace_schema_metadata(metadata)
                    data = parquet_bytes(table)
                    sha = hashlib.sha256(data).hexdigest()
                    path = COMPACT_SHARD.format(round=k, digest=sha[:16])
                    root.write_bytes_atomic(path, data)
                    manifest.compacted.append(CompactedRecord(path=path, rows=table.num_rows, sha256=sha, covers=covers))
                    report.shards_in += len(group)
                    report.shards_out += 1
                    report.rows += table.num_rows
                if groups:
                    write_manifest(root, manifest)
                    report.rounds.append(k)
                if prune:
                    for p, s, record in manifest.shard_records():
                        if (p, s) in manifest.covered() and root.exists(record.path):
                            root.delete(record.path)
                            report.pruned += 1
        if report.shards_in:
            dataset = Dataset(root)
            parent = dataset.latest_version()
            version = write_version(
                dataset,
                changed={"compacted": {"rounds": report.rounds, "shards_in": report.shards_in,
                                       "shards_out": report.shards_out, "rows": report.rows}},
                generator=parent.generator if parent else None, backend=parent.backend if parent else None,
                protocol=parent.protocol if parent else None,
            )
            report.version = version.version if version else None
    return report
