"""The loop manifest ``loops/<name>/_loop.json`` as typed, frozen dataclasses.

A loop (``ugg-pipeline loop``) runs rounds of four steps each: ``label``
(sample with the previous round's generator, ranked by its discriminator, and
simulate), ``train-disc`` and ``train-gen`` (warm-started from the previous
round's checkpoints, trained on every row the loop has labelled so far) and
``report``. The manifest records, per round and step, the status
(``pending`` → ``running`` → ``done``), a digest of the step's inputs, its
outputs (the dataset round, checkpoint folders and weight hashes, the round's
success rates) and its timing, so a killed driver resumes at the step it
was in. ``inputs`` fixes what the loop makes; a run with other inputs is
refused by comparing ``inputs_digest``. Timing fields (:data:`TIMING_FIELDS`)
are the only ones that differ between a killed-and-resumed loop and one that
ran through.

"Step" is the loop's word; a "stage" is one unit of a labelling chain (``workers.stages``). The file
keeps the v1 keys ``stages`` and ``stage`` for the steps, so manifests written before stay readable.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, ClassVar

from schemas.codec import decoding, from_data, read_document, to_data

#: Version of the loop manifest layout.
LOOP_MANIFEST_VERSION = "1.0"
LOOP_STEPS = ("label", "train-disc", "train-gen", "report")
STEP_STATUSES = ("pending", "running", "done")
#: ``complete``: every requested round done; ``stopped``: early stop (success did not rise for ``patience`` rounds).
LOOP_STATUSES = ("running", "complete", "stopped")
#: Fields that say when and how long, not what: left out when two manifests are compared.
TIMING_FIELDS = ("started_at", "finished_at", "seconds", "created_at", "updated_at")


class LoopManifestError(ValueError):
    """A loop manifest that cannot be read; the message names the file and the field."""


def digest_of(value: Any) -> str:
    """16 hex of the sha256 of ``value`` as canonical JSON: the inputs digest of a loop or a step."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=list)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class StepRecord:
    """One step of one round: what it was made from (``inputs_digest``), what it made (``outputs``), and when.

    ``seconds`` sums the wall time of every run of the step (a resumed step adds its second run)."""

    step: str
    status: str = "pending"
    inputs_digest: str | None = None
    outputs: dict[str, Any] = field(default_factory=dict)
    started_at: str | None = None
    finished_at: str | None = None
    seconds: float = 0.0

    #: The file's v1 key for the step's name.
    JSON_NAMES: ClassVar[dict[str, str]] = {"step": "stage"}


@dataclass(frozen=True)
class LoopRound:
    """Round ``index`` of the loop (0, 1, ...), labelled into dataset round ``round``."""

    index: int
    round: int
    steps: tuple[StepRecord, ...] = tuple(StepRecord(name) for name in LOOP_STEPS)

    #: The file's v1 key for the steps.
    JSON_NAMES: ClassVar[dict[str, str]] = {"steps": "stages"}

    def step(self, name: str) -> StepRecord:
        return self.steps[LOOP_STEPS.index(name)]

    def with_step(self, record: StepRecord) -> LoopRound:
        steps = list(self.steps)
        steps[LOOP_STEPS.index(record.step)] = record
        return dataclasses.replace(self, steps=tuple(steps))

    @property
    def done(self) -> bool:
        return all(s.status == "done" for s in self.steps)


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
    #: Started over with ``--force``: its label steps may replace dataset rounds made from other inputs.
    replace_rounds: bool = False
    created_at: str = ""
    updated_at: str = ""
    schema_version: str = LOOP_MANIFEST_VERSION

    def round_of(self, index: int) -> LoopRound:
        """Loop round ``index``, a fresh one (every step pending) if the manifest has none yet."""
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

    def to_json(self) -> str:
        return json.dumps(to_data(self), indent=1, sort_keys=True) + "\n"

    def without_timing(self) -> dict[str, Any]:
        """The manifest as a dict with every :data:`TIMING_FIELDS` entry removed, for comparisons."""
        def strip(value: Any) -> Any:
            if isinstance(value, dict):
                return {k: strip(v) for k, v in value.items() if k not in TIMING_FIELDS}
            if isinstance(value, list):
                return [strip(v) for v in value]
            return value

        return strip(to_data(self))

    @classmethod
    def from_json(cls, text: str, source: str = "_loop.json") -> LoopManifest:
        data = read_document(text, source, LoopManifestError, version_key="schema_version",
                             expected=LOOP_MANIFEST_VERSION, what="loop manifest version",
                             advice=" (start the loop again under another --name)")
        with decoding(source, LoopManifestError):
            manifest = from_data(cls, data)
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
            if tuple(s.step for s in loop_round.steps) != LOOP_STEPS:
                raise LoopManifestError(f"{source}: round {position}: steps must be {', '.join(LOOP_STEPS)}")
            for record in loop_round.steps:
                if record.status not in STEP_STATUSES:
                    raise LoopManifestError(f"{source}: round {position} {record.step}: status {record.status!r} "
                                            f"is not one of {STEP_STATUSES}")
