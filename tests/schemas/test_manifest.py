import dataclasses

import pytest

from schemas.manifest import DrawRecord, ManifestError, RoundInputs, RoundManifest, RoundPart, ShardRecord


def _inputs(**changes) -> RoundInputs:
    base = RoundInputs(
        generator="seed-v1", generator_params={"iterations": 200}, checkpoint_sha256=None, block_size=32,
        backend="sapien", protocol="gravity-6dir-v1", protocol_params={"steps": 100}, seed=0,
        catalogue_params={"decompose": {"threshold": 0.08}},
    )
    return dataclasses.replace(base, **changes)


def _part(**changes) -> RoundPart:
    base = RoundPart(part=0, shards=2, request={"objects": "builtin:1"},
                     draws=[DrawRecord(0, "aa", "a", 0.1, 0, 4, 11), DrawRecord(1, "aa", "a", 0.08, 0, 4, 12)])
    return dataclasses.replace(base, **changes)


def _manifest(**changes) -> RoundManifest:
    inputs = _inputs()
    return dataclasses.replace(RoundManifest(round=0, inputs=inputs, inputs_digest=inputs.digest(), parts=[_part()]), **changes)


def test_round_trip_preserves_every_field_and_lists_what_was_drawn():
    record = ShardRecord("rounds/round-0000/part-0000-shard-00001-of-00002.parquet", 10, "0" * 64, 3, 1.5, 1, 2)
    manifest = _manifest(parts=[_part(written={1: record})])
    text = manifest.to_json()
    back = RoundManifest.from_json(text)
    assert back == manifest
    assert back.drawn() == {("aa", 0.1): 4, ("aa", 0.08): 4}
    assert '"aa@0.1": 4' in text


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
        ('{"schema_version": "2.0"}', "missing field 'inputs'"),
        ('{"schema_version": "1.0"}', "manifest version 1.0, this code reads 2.0"),
    ],
)
def test_unreadable_manifests_name_the_file_and_the_problem(text, message):
    with pytest.raises(ManifestError, match=message):
        RoundManifest.from_json(text, "m.json")


def test_complete_manifest_must_list_every_shard_and_only_valid_ones():
    with pytest.raises(ManifestError, match="complete but some shards"):
        _manifest(status="complete").check()
    with pytest.raises(ManifestError, match="shard 7 outside"):
        _manifest(parts=[_part(written={7: ShardRecord("x", 1, "0" * 64, 0, 0.0, 1)})]).check()
    with pytest.raises(ManifestError, match="status 'done'"):
        _manifest(status="done").check()
    overlapping = _part(draws=[DrawRecord(0, "aa", "a", 0.1, 0, 4, 11), DrawRecord(1, "aa", "a", 0.1, 2, 4, 12)])
    with pytest.raises(ManifestError, match="drawn twice"):
        _manifest(parts=[overlapping]).check()


def test_round_inputs_record_the_hand_and_a_shadowhand_round_digests_as_before_hands_were_recorded():
    from schemas.manifest import _DEFAULT_HAND
    from ugg.hand.registry import DEFAULT_HAND, get_hand

    assert _DEFAULT_HAND == DEFAULT_HAND
    before = _inputs(hand=None)  # a manifest written before 1.1
    shadow = _inputs(hand=get_hand("shadow").identity)
    leap = _inputs(hand=get_hand("leap").identity)
    assert shadow.digest() == before.digest() and shadow.hand_id == before.hand_id == "shadow"
    assert leap.digest() != shadow.digest() and leap.hand_id == "leap" and "hand" in leap.differences(shadow)
    other_digest = dataclasses.replace(leap, hand={"id": "leap", "digest": "0" * 16})
    assert other_digest.digest() != leap.digest()
