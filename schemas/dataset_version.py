"""A dataset version ``versions/vNNNN.json``: the exact files a reader pinned to it reads.

A version lists every grasp shard (by round) and every catalogue part with
its sha256, byte size and row count, the ids of what made the newest labels
(generator, backend, protocol), its parent version, what changed since the
parent, and the refresh's memory of its sources (each source file's sha256
and the object id it gave, or the reason it was quarantined) so that the next
refresh recognises unchanged files without reading them as meshes.

A version file is created once (``Root.create_exclusive``) and never
rewritten; ``dataset compact`` and ``refresh`` write new ones.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from schemas.codec import decoding, from_data, read_document, to_data

#: Version of the version-file layout.
DATASET_VERSION_FORMAT = "1.0"


class VersionError(ValueError):
    """A version file that cannot be read, or whose files are gone or changed."""


@dataclass(frozen=True)
class FileRecord:
    """One file of a version; ``round`` is the round of a grasp shard (``None`` for a catalogue part)."""

    path: str
    rows: int
    sha256: str
    bytes: int
    round: int | None = None


@dataclass(frozen=True)
class SourceRecord:
    """What a refresh learnt about one source file: its bytes' sha256 and the object id, or why it was refused."""

    sha256: str
    object_id: str | None = None
    reason: str | None = None


@dataclass
class DatasetVersion:
    version: int
    parent: int | None
    created_at: str
    shards: list[FileRecord]
    catalogue: list[FileRecord]
    #: Ids of the generator, backend and protocol of the labels the newest refresh asked for.
    generator: str | None = None
    backend: str | None = None
    protocol: str | None = None
    sources: dict[str, SourceRecord] = field(default_factory=dict)
    changed: dict[str, Any] = field(default_factory=dict)
    format: str = DATASET_VERSION_FORMAT

    @property
    def rows(self) -> int:
        return sum(s.rows for s in self.shards)

    def files(self) -> list[FileRecord]:
        return [*self.catalogue, *self.shards]

    def same_content(self, other: DatasetVersion | None) -> bool:
        """Whether ``other`` pins the same files and remembers the same sources (a new version would say nothing new)."""
        if other is None:
            return False
        return (
            {(f.path, f.sha256) for f in self.files()} == {(f.path, f.sha256) for f in other.files()}
            and self.sources == other.sources
        )

    def to_json(self) -> str:
        return json.dumps(to_data(self), indent=1, sort_keys=True) + "\n"

    @classmethod
    def from_json(cls, text: str, source: str = "version") -> DatasetVersion:
        data = read_document(text, source, VersionError, version_key="format", expected=DATASET_VERSION_FORMAT,
                             what="version format")
        with decoding(source, VersionError):
            return from_data(cls, data)
