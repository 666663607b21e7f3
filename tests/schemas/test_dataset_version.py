"""Dataset version files and the manifest's compacted shards, as data."""

from __future__ import annotations

import pytest

from schemas.dataset_version import DatasetVersion, FileRecord, SourceRecord, VersionError
from schemas.manifest import (
    CompactedRecord,
    DrawRecord,
    ManifestError,
    RoundInputs,
    RoundManifest,
    RoundPart,
    ShardRecord,
)


def _version(**changes) -> DatasetVersion:
    fields = dict(
        version=3, parent=2, created_at="2026-01-01T00:00:00+00:00",
        shards=[FileRecord("rounds/round-0000/part-0000-shard-00000-of-00001.parquet", 4, "a" * 64, 100, 0)],
        catalogue=[FileRecord("objects/objects-0123.parquet", 2, "b" * 64, 50)],
        generator="seed-v1", backend="sapien-gravity-v1", protocol="gravity-6dir-v1",
        sources={"file:///x.obj": SourceRecord("c" * 64, "0123456789abcdef")}, changed={"round": 0},
    )
    return DatasetVersion(**(fields | changes))


def test_a_version_survives_json_and_compares_by_files_and_sources():
    version = _version()
    again = DatasetVersion.from_json(version.to_json())
    assert again == version and again.rows == 4
    assert version.same_content(_version(version=4, parent=3, changed={"note": "x"}))
    assert not version.same_content(_version(sources={}))
    assert not version.same_content(_version(catalogue=[]))
    assert not version.same_content(None)


@pytest.mark.parametrize("text, message", [
    ("{", "not JSON"), ('{"format": "1.0"}', "missing field"), ('{"format": "9.0"}', "version format 9.0"),
])
def test_unreadable_versions_name_the_file(text, message):
    with pytest.raises(VersionError, match=message):
        DatasetVersion.from_json(text, source="v0007.json")


def _manifest(compacted) -> RoundManifest:
    inputs = RoundInputs("seed-v1", {}, None, 2, "sapien-gravity-v1", "gravity-6dir-v1", {}, 0, {})
    part = RoundPart(0, 2, {}, [DrawRecord(0, "o", "box", 0.1, 0, 2, 1), DrawRecord(1, "o", "box", 0.1, 2, 2, 2)],
                     written={0: ShardRecord("s0", 2, "a" * 64, 1, 0.1, 1), 1: ShardRecord("s1", 2, "b" * 64, 1, 0.1, 1)})
    return RoundManifest(0, inputs, inputs.digest(), "complete", [part], compacted=compacted)


def test_compacted_shards_stand_for_the_shards_they_cover():
    manifest = _manifest([CompactedRecord("c", 4, "c" * 64, [[0, 0], [0, 1]])])
    manifest.check()
    assert manifest.files() == [("c", 4, "c" * 64)] and manifest.rows == 4
    assert RoundManifest.from_json(manifest.to_json()).compacted == manifest.compacted


@pytest.mark.parametrize("covers", [[[0, 5]], [[0, 0], [0, 0]], []])
def test_a_compacted_shard_must_cover_distinct_written_shards(covers):
    with pytest.raises(ManifestError, match="compacted"):
        _manifest([CompactedRecord("c", 4, "c" * 64, covers)]).check()
