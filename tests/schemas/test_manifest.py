import dataclasses

import pytest

from schemas.manifest import ManifestError, RoundInputs, RoundManifest, ShardRecord


def _inputs(**changes) -> RoundInputs:
    base = RoundInputs(
        objects="builtin:8", object_set_digest="abc", generator="seed-v1", generator_params={"iterations": 200},
        checkpoint_sha256=None, backend="sapien", protocol="gravity-6dir-v1", protocol_params={"steps": 100},
        seed=0, shards=2, candidates_per_object=4, scales=[0.06, 0.08],
    )
    return dataclasses.replace(base, **changes)


def _manifest(**changes) -> RoundManifest:
    inputs = _inputs()
    return dataclasses.replace(RoundManifest(round=0, inputs=inputs, inputs_digest=inputs.digest()), **changes)


def test_round_trip_preserves_every_field():
    manifest = _manifest(shards={1: ShardRecord("rounds/round-0000/shard-00001-of-00002.parquet", 10, "0" * 64, 3, 1.5, 1)})
    back = RoundManifest.from_json(manifest.to_json())
    assert back == manifest


def test_inputs_digest_changes_with_any_input_and_differences_name_it():
    assert _inputs().digest() == _inputs().digest()
    assert _inputs(seed=1).digest() != _inputs().digest()
    assert _inputs(seed=1, backend="pybullet").differences(_inputs()) == ["backend", "seed"]


def test_edited_inputs_are_detected():
    text = _manifest().to_json().replace('"seed": 0', '"seed": 5')
    with pytest.raises(ManifestError, match="inputs_digest does not match"):
        RoundManifest.from_json(text, "m.json")


@pytest.mark.parametrize(
    "text, message",
    [
        ("not json", "m.json: not JSON"),
        ("[]", "expected an object"),
        ('{"schema_version": "1.0"}', "missing field 'inputs'"),
    ],
)
def test_unreadable_manifests_name_the_file_and_the_problem(text, message):
    with pytest.raises(ManifestError, match=message):
        RoundManifest.from_json(text, "m.json")


def test_complete_manifest_must_list_every_shard_and_only_valid_ones():
    with pytest.raises(ManifestError, match="complete but lists 0 of 2"):
        _manifest(status="complete").check()
    with pytest.raises(ManifestError, match="shard 7 outside"):
        _manifest(shards={7: ShardRecord("x", 1, "0" * 64, 0, 0.0, 1)}).check()
    with pytest.raises(ManifestError, match="status 'done'"):
        _manifest(status="done").check()
