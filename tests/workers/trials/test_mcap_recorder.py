import json

import pytest

from workers.mcap_recorder import OBJECT_FRAME, SCENE_TOPIC, TRANSFORM_TOPIC, record_trial
from workers.trials import make_backend
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

EVERY = 10


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, sphere, power_grasp):
    backend = make_backend("sapien-gravity-v2")
    path = tmp_path_factory.mktemp("mcap") / "trial.mcap"
    recording = record_trial(backend, sphere, power_grasp, path, direction="+y", every_steps=EVERY)
    labels = backend.run(sphere, power_grasp[None])
    return backend, path, recording, labels


def test_recording_has_the_foxglove_channels_schemas_and_counts(recorded):
    from mcap.reader import make_reader

    backend, path, recording, _ = recorded
    bodies = len(SHADOW.link_names) + 1  # every hand link and the object
    steps = backend.protocol.physics_steps
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        channels = {channel.topic: channel for channel in summary.channels.values()}
        assert set(channels) == {SCENE_TOPIC, TRANSFORM_TOPIC}
        assert summary.schemas[channels[SCENE_TOPIC].schema_id].name == "foxglove.SceneUpdate"
        assert summary.schemas[channels[TRANSFORM_TOPIC].schema_id].name == "foxglove.FrameTransform"
        assert all(channel.message_encoding == "json" for channel in channels.values())
        assert all(summary.schemas[c.schema_id].encoding == "jsonschema" for c in channels.values())
        counts = summary.statistics.channel_message_counts
        assert counts[channels[SCENE_TOPIC].id] == 1
        assert counts[channels[TRANSFORM_TOPIC].id] == (steps // EVERY + 1) * bodies == recording.transform_messages
        messages = [(channel.topic, json.loads(message.data)) for _, channel, message in reader.iter_messages()]
        metadata = {record.name: record.metadata for record in reader.iter_metadata()}
    scene = next(data for topic, data in messages if topic == SCENE_TOPIC)
    frames = {entity["frame_id"] for entity in scene["entities"]}
    assert OBJECT_FRAME in frames
    assert frames - {OBJECT_FRAME} == {SHADOW.link_names[p.link] for p in SHADOW.description.primitives}
    obj_entity = next(e for e in scene["entities"] if e["frame_id"] == OBJECT_FRAME)
    assert len(obj_entity["triangles"]) == 1 and len(obj_entity["triangles"][0]["points"]) % 3 == 0
    last = [data for topic, data in messages if topic == TRANSFORM_TOPIC][-bodies:]
    assert {t["child_frame_id"] for t in last} == set(SHADOW.link_names) | {OBJECT_FRAME}
    assert last[0]["timestamp"]["sec"] * 10**9 + last[0]["timestamp"]["nsec"] == pytest.approx(
        steps * backend.protocol.physics_dt_s * 1e9, abs=1e3
    )
    trial = metadata["trial"]
    assert trial["protocol_params"] == backend.protocol.to_json() and trial["backend"] == backend.name
    assert trial["direction"] == "+y"


def test_recorded_outcome_matches_the_label_of_that_direction(recorded):
    _, _, recording, labels = recorded
    plus_y = 2
    assert recording.held == labels.dir_held[0, plus_y]
    assert recording.displacement_m == pytest.approx(float(labels.dir_displacement_m[0, plus_y]), abs=1e-7)
