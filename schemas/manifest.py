"""The round manifest ``rounds/round-KKKK/_manifest.json`` as a typed dataclass.

``inputs`` fixes what every candidate and label of the round is made from
(generator identity, backend, protocol, seed, catalogue parameters); a run
with other inputs into the same round is refused by comparing
``inputs_digest``. What a round *contains* may grow: each run that adds
candidates, objects or scales appends a :class:`RoundPart` holding the draws
it added (``workers.plan``) and its shards; earlier parts are never rewritten.

The manifest is written once a part is planned (so its plan survives a kill)
and again after every shard: a shard listed under ``written`` exists with the
given sha256 unless it was damaged afterwards, which resume checks.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from typing import Any

from schemas.codec import decoding, read_document
from ugg.conventions import scale_key

#: The registry's default hand (``ugg.hand.registry.DEFAULT_HAND``, kept here so that reading a
#: manifest imports no hand code; tests/schemas checks the two agree).
_DEFAULT_HAND = "shadow"

#: Version of the manifest layout (2: parts and draws; 1 had one fixed shard plan per round).
#: ``compacted`` is optional (absent means none), so adding it kept the version.
MANIFEST_VERSION = "2.0"
ROUND_STATUSES = ("running", "complete")


class ManifestError(ValueError):
    """A manifest that cannot be read; the message names the file and the field."""


@dataclass(frozen=True)
class RoundInputs:
    """Everything that determines a round's candidates and labels (not how many there are)."""

    generator: str
    generator_params: dict[str, Any]
    checkpoint_sha256: str | None
    block_size: int
    backend: str
    protocol: str
    protocol_params: dict[str, Any]
    seed: int
    catalogue_params: dict[str, Any]
    #: The candidate scorer (discriminator) and its keep rule, when the round ranks candidates.
    scorer: dict[str, Any] | None = None
    #: The hand of every row (``Hand.identity``: registry id and 16 hex of its MJCF digest); ``None`` in
    #: manifests written before hands were recorded, whose rounds are ShadowHand rounds.
    hand: dict[str, str] | None = None

    def digest(self) -> str:
        """16 hex of sha256 over the inputs. A round of the default hand (the ShadowHand) digests as it
        did before hands were recorded, so its existing roots resume unchanged; another hand's
        identity (id and MJCF digest) is part of the digest."""
        values = asdict(self)
        if values["hand"] is None or values["hand"].get("id") == _DEFAULT_HAND:
            del values["hand"]
        text = json.dumps(values, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def hand_id(self) -> str:
        """The registry id of the round's hand (the default hand for rounds that record none)."""
        return self.hand["id"] if self.hand else _DEFAULT_HAND

    def differences(self, other: RoundInputs) -> list[str]:
        """Names of the fields that differ, for a refusal message a user can act on."""
        mine, theirs = asdict(self), asdict(other)
        return [key for key in mine if mine[key] != theirs[key]]


@dataclass(frozen=True)
class ShardRecord:
    path: str
    rows: int
    sha256: str
    successes: int
    sim_time_s: float
    attempts: int
    errors: int = 0


@dataclass(frozen=True)
class DrawRecord:
    """One draw of a part and the shard it went to (see ``workers.plan.WorkItem``)."""

    shard: int
    object_id: str
    object_name: str
    scale: float
    first: int
    count: int
    seed: int

    def to_list(self) -> list:
        return [self.shard, self.object_id, self.object_name, self.scale, self.first, self.count, self.seed]

    @classmethod
    def from_list(cls, values: list) -> DrawRecord:
        shard, object_id, object_name, scale, first, count, seed = values
        return cls(int(shard), str(object_id), str(object_name), float(scale), int(first), int(count), int(seed))


@dataclass(frozen=True)
class CompactedRecord:
    """A shard written by ``dataset compact``: the rows of the ``covers`` shards ``[part, shard]``, in that order."""

    path: str
    rows: int
    sha256: str
    covers: list[list[int]]


@dataclass
class RoundPart:
    """The draws one run added to a round and their shards."""

    part: int
    shards: int
    request: dict[str, Any]
    draws: list[DrawRecord]
    written: dict[int, ShardRecord] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return len(self.written) == self.shards


@dataclass
class RoundManifest:
    round: int
    inputs: RoundInputs
    inputs_digest: str
    status: str = "running"
    parts: list[RoundPart] = field(default_factory=list)
    package_versions: dict[str, str] = field(default_factory=dict)
    #: Compacted shards, each standing for the written shards it covers (those may be pruned).
    compacted: list[CompactedRecord] = field(default_factory=list)
    created_at: str = ""
    updated_at: str = ""
    schema_version: str = MANIFEST_VERSION

    def drawn(self) -> dict[tuple[str, float], int]:
        """Candidates drawn so far per ``(object_id, scale_key)`` (planned parts included)."""
        counts: dict[tuple[str, float], int] = {}
        for part in self.parts:
            for draw in part.draws:
                key = (draw.object_id, scale_key(draw.scale))
                counts[key] = max(counts.get(key, 0), draw.first + draw.count)
        return counts

    def shard_records(self) -> list[tuple[int, int, ShardRecord]]:
        """``(part, shard, record)`` of every written shard, in order."""
        return [(p.part, s, r) for p in self.parts for s, r in sorted(p.written.items())]

    def covered(self) -> set[tuple[int, int]]:
        """``(part, shard)`` of every shard a compacted shard stands for."""
        return {(int(p), int(s)) for record in self.compacted for p, s in record.covers}

    def files(self) -> list[tuple[str, int, str]]:
        """``(path, rows, sha256)`` of the files that hold the round's rows now: the compacted shards
        first, then every written shard no compacted shard covers."""
        covered = self.covered()
        return [(c.path, c.rows, c.sha256) for c in self.compacted] + [
            (r.path, r.rows, r.sha256) for p, s, r in self.shard_records() if (p, s) not in covered
        ]

    @property
    def rows(self) -> int:
        return sum(rows for _, rows, _ in self.files())

    def to_json(self) -> str:
        data = asdict(self)
        data["parts"] = [
            {
                "part": p.part,
                "shards": p.shards,
                "request": p.request,
                "draws": [d.to_list() for d in p.draws],
                "written": {str(k): asdict(v) for k, v in sorted(p.written.items())},
            }
            for p in self.parts
        ]
        # Derived, for people and SQL readers: candidates drawn per object@scale.
        data["drawn"] = {f"{oid}@{sc:g}": n for (oid, sc), n in sorted(self.drawn().items())}
        return json.dumps(data, indent=1, sort_keys=True) + "\n"

    @classmethod
    def from_json(cls, text: str, source: str = "_manifest.json") -> RoundManifest:
        data = read_document(text, source, ManifestError, version_key="schema_version", expected=MANIFEST_VERSION,
                             what="manifest version", advice=" (relabel the round into a new root, or with --force)")
        with decoding(source, ManifestError):
            version = str(data["schema_version"])
            inputs = RoundInputs(**data["inputs"])
            parts = [
                RoundPart(
                    part=int(p["part"]),
                    shards=int(p["shards"]),
                    request=dict(p["request"]),
                    draws=[DrawRecord.from_list(d) for d in p["draws"]],
                    written={int(k): ShardRecord(**v) for k, v in p.get("written", {}).items()},
                )
                for p in data.get("parts", [])
            ]
            manifest = cls(
                round=int(data["round"]),
                inputs=inputs,
                inputs_digest=str(data["inputs_digest"]),
                status=str(data["status"]),
                parts=parts,
                package_versions=dict(data.get("package_versions", {})),
                compacted=[CompactedRecord(**c) for c in data.get("compacted", [])],
                created_at=str(data.get("created_at", "")),
                updated_at=str(data.get("updated_at", "")),
                schema_version=version,
            )
        manifest.check(source)
        return manifest

    def check(self, source: str = "_manifest.json") -> None:
        if self.status not in ROUND_STATUSES:
            raise ManifestError(f"{source}: status '{self.status}' is not one of {ROUND_STATUSES}")
        if self.inputs_digest != self.inputs.digest():
            raise ManifestError(f"{source}: inputs_digest does not match inputs (edited by hand?)")
        seen: dict[tuple[str, float], set[int]] = {}
        for index, part in enumerate(self.parts):
            if part.part != index:
                raise ManifestError(f"{source}: part {part.part} listed at position {index}")
            for draw in part.draws:
                if not 0 <= draw.shard < part.shards or draw.count < 1 or draw.first < 0:
                    raise ManifestError(f"{source}: part {index}: bad draw {draw.to_list()}")
                indices = seen.setdefault((draw.object_id, scale_key(draw.scale)), set())
                span = set(range(draw.first, draw.first + draw.count))
                if indices & span:
                    raise ManifestError(f"{source}: part {index}: candidates of {draw.object_id}@{draw.scale:g} drawn twice")
                indices |= span
            for shard, record in part.written.items():
                if not 0 <= shard < part.shards:
                    raise ManifestError(f"{source}: part {index}: shard {shard} outside 0..{part.shards - 1}")
                if record.rows < 0 or len(record.sha256) != 64:
                    raise ManifestError(f"{source}: part {index}: shard {shard}: bad rows or sha256")
        written = {(p, s) for p, s, _ in self.shard_records()}
        for record in self.compacted:
            covers = {(int(p), int(s)) for p, s in record.covers}
            if not covers or not covers <= written or len(record.sha256) != 64:
                raise ManifestError(f"{source}: compacted shard {record.path} covers shards that are not written")
        if len(self.covered()) != sum(len(c.covers) for c in self.compacted):
            raise ManifestError(f"{source}: a shard is covered by two compacted shards")
        if self.status == "complete" and not all(p.complete for p in self.parts):
            raise ManifestError(f"{source}: complete but some shards are not written")
