"""The loop manifest: a round trip, refusals in one line naming the file, and comparisons without timing."""

from __future__ import annotations

import dataclasses
import json

import pytest

from orchestration.loop import early_stop_reason
from schemas.loop_manifest import LOOP_STEPS, LoopManifest, LoopManifestError, StepRecord, digest_of


def _manifest() -> LoopManifest:
    inputs = {"objects": "builtin:3", "scales": [0.1], "keep": None}
    manifest = LoopManifest("demo", inputs, digest_of(inputs), first_round=2, held_out_objects=("ab", "cd"))
    first = manifest.round_of(0)
    first = first.with_step(StepRecord("label", "done", "0123", {"round": 2, "success": 0.5},
                                         "2026-01-01T00:00:00+00:00", "2026-01-01T00:01:00+00:00", 60.0))
    return manifest.with_round(first.with_step(StepRecord("train-disc", "running", "4567")))


def test_round_trip_keeps_every_field():
    manifest = _manifest()
    assert LoopManifest.from_json(manifest.to_json()) == manifest
    assert manifest.round_of(1).round == 3 and [s.status for s in manifest.round_of(1).steps] == ["pending"] * 4
    assert tuple(s.step for s in manifest.rounds[0].steps) == LOOP_STEPS


def test_without_timing_drops_only_when_and_how_long():
    manifest = _manifest()
    later = dataclasses.replace(manifest, created_at="x", updated_at="y")
    record = later.rounds[0].step("label")
    later = later.with_round(later.rounds[0].with_step(dataclasses.replace(record, seconds=1.0, started_at="z")))
    assert later.without_timing() == manifest.without_timing()
    other = later.with_round(later.rounds[0].with_step(dataclasses.replace(record, outputs={"round": 2, "success": 0.6})))
    assert other.without_timing() != manifest.without_timing()


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d.update(inputs={**d["inputs"], "keep": 3}), "inputs_digest does not match"),
    (lambda d: d.update(schema_version="2.0"), "loop manifest version 2.0"),
    (lambda d: d["rounds"][0]["stages"][1].update(status="half"), "status 'half'"),
    (lambda d: d["rounds"][0].update(round=7), "listed at position 0"),
    (lambda d: d.pop("first_round"), "missing field 'first_round'"),
])
def test_a_damaged_manifest_is_refused_in_one_line_naming_the_file(edit, message):
    data = json.loads(_manifest().to_json())
    edit(data)
    with pytest.raises(LoopManifestError) as refused:
        LoopManifest.from_json(json.dumps(data), source="ROOT/loops/demo/_loop.json")
    text = str(refused.value)
    assert text.startswith("ROOT/loops/demo/_loop.json: ") and message in text and "\n" not in text


def test_early_stop_after_patience_rounds_without_a_new_best():
    assert early_stop_reason([0.2, 0.3, 0.4], 1) is None
    assert early_stop_reason([0.2, 0.3, 0.3], 2) is None
    reason = early_stop_reason([0.2, 0.3, 0.3, 0.25], 2)
    assert reason.startswith("success has not risen for 2 rounds") and "in round 1" in reason
    assert "in round 7; round 8: 10.0 %" in early_stop_reason([0.5, 0.1], 1, [7, 8])
    assert early_stop_reason([0.5, 0.1], None) is None
    assert early_stop_reason([None, 0.0], 1) is not None  # a round with no rows does not count as a rise
