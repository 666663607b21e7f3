"""The loop manifest ``loops/<name>/_loop.json`` as typed, frozen dataclasses.

A loop (``ugg-pipeline loop``) runs rounds of four stages each: ``label``
(sample with the previous round's generator, ranked by its discriminator, and
simulate), ``train-disc`` and ``train-gen`` (warm-started from the previous
round's checkpoints, trained on every row the loop has labelled so far) and
``report``. The manifest records, per round and stage, the status
(``pending`` → ``running`` → ``done``), a digest of the stage's inputs, its
outputs (the dataset round, checkpoint folders and weight hashes, the round's
success rates) and its timing, so a killed driver resumes at the stage it
was in. ``inputs`` fixes what the loop makes; a run with other inputs is
refused by comparing ``inputs_digest``. Timing fields (:data:`TIMING_FIELDS`)
are the only ones that differ between a killed-and-resumed loop and one that
ran through.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

from schemas.version import major

#: Version of the loop manifest layout.
LOOP_MANIFEST_VERSION = "1.0"
LOOP_STAGES = ("label", "train-disc", "train-gen", "report")
STAGE_STATUSES = ("pending", "running", "done")
#: ``complete``: every requested round done; ``stopped``: early stop (success did not rise for ``patience`` rounds).
LOOP_STATUSES = ("running", "complete", "stopped")
#: Fields that say when and how long, not what: left out when two manifests are compared.
TIMING_FIELDS = ("started_at", "finished_at", "seconds", "created_at", "updated_at")


class LoopManifestError(ValueError):
    """A loop manifest that cannot be read; the message names the file and the field."""


def digest_of(value: Any) -> str:
    """16 hex of the sha256 of ``value`` as canonical JSON: the inputs digest of a loop or a stage."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=list)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class StageRecord:
    """One stage of one round: what it was made from (``inputs_digest``), what it made (``outputs``), and when.

    ``seconds`` sums the wall time of every run of the stage (a resumed stage adds its second run)."""

    stage: str
    status: str = "pending"
    inputs_digest: str | None = None
    outputs: dict[str, Any] = field(default_factory=dict)
    started_at: str | None = None
    finished_at: str | None = None
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StageRecord:
        return cls(stage=str(data["stage"]), status=str(data["status"]), inputs_digest=data.get("inputs_digest"),
                   outputs=dict(data.get("outputs") or {}), started_at=data.get("started_at"),
                   finished_at=data.get("finished_at"), seconds=float(data.get("seconds", 0.0)))


@dataclass(frozen=True)
class LoopRound:
    """Round ``index`` of the loop (0, 1, ...), labelled into dataset round ``round``."""

    index: int
    round: int
    stages: tuple[StageRecord, ...] = tuple(StageRecord(name) for name in LOOP_STAGES)

    def stage(self, name: str) -> StageRecord:
        return self.stages[LOOP_STAGES.index(name)]

    def with_stage(self, record: StageRecord) -> LoopRound:
        stages = list(self.stages)
        stages[LOOP_STAGES.index(record.stage)] = record
        return dataclasses.replace(self, stages=tuple(stages))

    @property
    def done(self) -> bool:
        return all(s.status == "done" for s in self.stages)

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "round": self.round, "stages": [s.to_dict() for s in self.stages]}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LoopRound:
        return cls(index=int(data["index"]), round=int(data["round"]),
                   stages=tuple(StageRecord.from_dict(s) for s in data["stages"]))


@dataclass(frozen=True)
class LoopManifest:
    """A loop's record; ``held_out_objects`` is ``None`` until round 0 has catalogued the loop's objects."""

    name: str
    inputs: dict[str, Any]
    inputs_digest: str
    #: The dataset round of loop round 0 (the first free round when the loop began).
    first_round: int
    held_out_objects: tuple[str, ...] | None = None
    rounds: tuple[LoopRound, ...] = ()
    status: str = "running"
    stop_reason: str | None = None
    #: Started over with ``--force``: its label stages may replace dataset rounds made from other inputs.
    replace_rounds: bool = False
    created_at: str = ""
    updated_at: str = ""
    schema_version: str = LOOP_MANIFEST_VERSION

    def round_of(self, index: int) -> LoopRound:
        """Loop round ``index``, a fresh one (every stage pending) if the manifest has none yet."""
        if index < len(self.rounds):
            return self.rounds[index]
        return LoopRound(index=index, round=self.first_round + index)

    def with_round(self, loop_round: LoopRound) -> LoopManifest:
        rounds = list(self.rounds)
        if loop_round.index < len(rounds):
            rounds[loop_round.index] = loop_round
        elif loop_round.index == len(rounds):
            rounds.append(loop_round)
        else:
            raise ValueError(f"loop round {loop_round.index} after {len(rounds)} rounds")
        return dataclasses.replace(self, rounds=tuple(rounds))

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "inputs": self.inputs, "inputs_digest": self.inputs_digest,
            "first_round": self.first_round,
            "held_out_objects": None if self.held_out_objects is None else list(self.held_out_objects),
            "rounds": [r.to_dict() for r in self.rounds], "status": self.status, "stop_reason": self.stop_reason,
            "replace_rounds": self.replace_rounds, "created_at": self.created_at, "updated_at": self.updated_at,
            "schema_version": self.schema_version,
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True) + "\n"

    def without_timing(self) -> dict[str, Any]:
        """The manifest as a dict with every :data:`TIMING_FIELDS` entry removed, for comparisons."""
        def strip(value: Any) -> Any:
            if isinstance(value, dict):
                return {k: strip(v) for k, v in value.items() if k not in TIMING_FIELDS}
            if isinstance(value, list):
                return [strip(v) for v in value]
            return value

        return strip(self.to_dict())

    @classmethod
    def from_json(cls, text: str, source: str = "_loop.json") -> LoopManifest:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise LoopManifestError(f"{source}: not JSON ({exc})") from None
        if not isinstance(data, dict):
            raise LoopManifestError(f"{source}: expected an object at the top level")
        try:
            version = str(data["schema_version"])
            if major(version) != major(LOOP_MANIFEST_VERSION):
                raise LoopManifestError(f"{source}: loop manifest version {version}, this code reads "
                                        f"{LOOP_MANIFEST_VERSION} (start the loop again under another --name)")
            held = data.get("held_out_objects")
            manifest = cls(
                name=str(data["name"]), inputs=dict(data["inputs"]), inputs_digest=str(data["inputs_digest"]),
                first_round=int(data["first_round"]),
                held_out_objects=None if held is None else tuple(str(o) for o in held),
                rounds=tuple(LoopRound.from_dict(r) for r in data.get("rounds", [])),
                status=str(data["status"]), stop_reason=data.get("stop_reason"),
                replace_rounds=bool(data.get("replace_rounds", False)),
                created_at=str(data.get("created_at", "")), updated_at=str(data.get("updated_at", "")),
                schema_version=version,
            )
        except KeyError as exc:
            raise LoopManifestError(f"{source}: missing field {exc}") from None
        except (TypeError, ValueError) as exc:
            if isinstance(exc, LoopManifestError):
                raise
            raise LoopManifestError(f"{source}: {exc}") from None
        manifest.check(source)
        return manifest

    def check(self, source: str = "_loop.json") -> None:
        if self.status not in LOOP_STATUSES:
            raise LoopManifestError(f"{source}: status {self.status!r} is not one of {LOOP_STATUSES}")
        if self.inputs_digest != digest_of(self.inputs):
            raise LoopManifestError(f"{source}: inputs_digest does not match inputs (edited by hand?)")
        for position, loop_round in enumerate(self.rounds):
            if loop_round.index != position or loop_round.round != self.first_round + position:
                raise LoopManifestError(f"{source}: round {loop_round.index} (dataset round {loop_round.round}) "
                                        f"listed at position {position}")
            if tuple(s.stage for s in loop_round.stages) != LOOP_STAGES:
                raise LoopManifestError(f"{source}: round {position}: stages must be {', '.join(LOOP_STAGES)}")
            for record in loop_round.stages:
                if record.status not in STAGE_STATUSES:
                    raise LoopManifestError(f"{source}: round {position} {record.stage}: status {record.status!r} "
                                            f"is not one of {STAGE_STATUSES}")
