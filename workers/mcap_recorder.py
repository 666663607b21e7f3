"""Record one gravity trial as an MCAP file that Foxglove replays.

Channels, all JSON-encoded with Foxglove's schemas:

- ``/scene`` (``foxglove.SceneUpdate``), once at the start: the object's convex
  parts as triangle lists in frame ``object``, and each hand link's collision
  primitives in its own frame (boxes as cubes, capsules as a cylinder between two
  spheres);
- ``/tf`` (``foxglove.FrameTransform``), at every recorded step: the pose of the
  object and of every hand link in frame ``world``, which is the trial's object
  frame at the start (gravity points along the trial's direction in it).

The file's metadata record ``trial`` holds the backend, the protocol and its
parameters, the object, the pose, the squeezed joints and the outcome of the
recorded direction, all as strings.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ugg.conventions import DIRECTION_NAMES
from ugg.errors import BadInput
from ugg.objects.instance import ObjectInstance

SCENE_TOPIC = "/scene"
TRANSFORM_TOPIC = "/tf"
WORLD_FRAME = "world"
OBJECT_FRAME = "object"
METADATA_NAME = "trial"

_HAND_COLOR = {"r": 0.85, "g": 0.65, "b": 0.5, "a": 0.8}
_OBJECT_COLOR = {"r": 0.3, "g": 0.5, "b": 0.9, "a": 0.9}


@dataclass(frozen=True)
class TrialRecording:
    """What :func:`record_trial` wrote: the file, the direction, the steps and the outcome."""

    path: Path
    direction: str
    steps: int
    transform_messages: int
    held: bool
    contact: bool
    displacement_m: float
    rotation_deg: float


def default_direction(dir_held: tuple[bool, ...]) -> str:
    """The direction worth watching: the first one the grasp did not hold, else -z."""
    for name, held in zip(DIRECTION_NAMES, dir_held):
        if not held:
            return name
    return "-z"


def record_trial(
    backend,
    obj: ObjectInstance,
    pose: np.ndarray,
    out_path: str | Path,
    direction: int | str = "-z",
    every_steps: int = 1,
) -> TrialRecording:
    """Simulate ``pose`` (31,) on ``obj`` in one ``direction`` (index or name, e.g. ``"-z"``) with
    ``backend``'s engine and protocol, and write it to ``out_path`` (``.mcap``).

    Every physics step of the protocol runs (no early stop, so a replay shows the
    whole trial); a transform set is written every ``every_steps`` steps and at the
    last one. The outcome is judged as the labels are; it matches the direction's
    label except where early stop cut a fallen direction short (not held either way).
    Raises ``ValueError`` for a pose the backend could not prepare.
    """
    from mcap.writer import Writer

    from workers.trials.backend import SlotStart, direction_held, rotation_angle_deg
    from workers.trials.prepare import prepare_candidates

    index = DIRECTION_NAMES.index(direction) if isinstance(direction, str) else int(direction)
    protocol = backend.protocol
    pose = np.asarray(pose, np.float64).reshape(-1)
    prepared = prepare_candidates(backend.hand, obj, pose[None], protocol)
    if prepared.error[0] is not None:
        raise BadInput(f"cannot record this pose: {prepared.error[0]}")
    engine = backend.engine_for(obj)
    engine.start(0, SlotStart(prepared.palm_position[0], prepared.palm_quaternion[0], prepared.squeezed_joints[0], index))
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    dt_ns = round(protocol.physics_dt_s * 1e9)
    transforms = 0
    try:
        with out_path.open("wb") as stream:
            writer = Writer(stream)
            writer.start(profile="", library="ugg-pipeline")
            scene_schema = writer.register_schema("foxglove.SceneUpdate", "jsonschema", json.dumps(SCENE_UPDATE_SCHEMA).encode())
            transform_schema = writer.register_schema(
                "foxglove.FrameTransform", "jsonschema", json.dumps(FRAME_TRANSFORM_SCHEMA).encode()
            )
            scene_channel = writer.register_channel(SCENE_TOPIC, "json", scene_schema)
            transform_channel = writer.register_channel(TRANSFORM_TOPIC, "json", transform_schema)
            writer.add_message(scene_channel, 0, json.dumps(_scene_update(obj, backend.hand)).encode(), 0)
            transforms += _write_transforms(writer, transform_channel, engine.body_poses(0), 0)
            for step in range(1, protocol.physics_steps + 1):
                engine.step(1)
                if step % every_steps == 0 or step == protocol.physics_steps:
                    transforms += _write_transforms(writer, transform_channel, engine.body_poses(0), step * dt_ns)
            state = engine.read([0])
            displacement = float(np.linalg.norm(state.position[0]))
            contact = bool(state.contact[0])
            recording = TrialRecording(
                path=out_path,
                direction=DIRECTION_NAMES[index],
                steps=protocol.physics_steps,
                transform_messages=transforms,
                held=direction_held(protocol, contact, displacement),
                contact=contact,
                displacement_m=displacement,
                rotation_deg=rotation_angle_deg(state.quaternion[0]),
            )
            writer.add_metadata(
                METADATA_NAME,
                {
                    "backend": backend.name,
                    "protocol": protocol.id,
                    "protocol_params": protocol.to_json(),
                    "object_id": obj.object_id,
                    "object_name": obj.name,
                    "scale": repr(float(obj.scale)),
                    "direction": recording.direction,
                    "hand_pose": json.dumps(pose.tolist()),
                    "squeezed_qpos": json.dumps(prepared.squeezed_joints[0].tolist()),
                    "max_penetration_m": repr(float(prepared.max_penetration_m[0])),
                    "held": json.dumps(recording.held),
                    "contact": json.dumps(contact),
                    "displacement_m": repr(displacement),
                    "rotation_deg": repr(recording.rotation_deg),
                },
            )
            writer.finish()
    finally:
        engine.park(0)
    return recording


def _write_transforms(writer, channel: int, poses: dict, time_ns: int) -> int:
    stamp = {"sec": time_ns // 1_000_000_000, "nsec": time_ns % 1_000_000_000}
    for name, (position, quaternion) in poses.items():
        message = {
            "timestamp": stamp,
            "parent_frame_id": WORLD_FRAME,
            "child_frame_id": OBJECT_FRAME if name == "object" else name,
            "translation": _vector(position),
            "rotation": _quaternion(quaternion),
        }
        writer.add_message(channel, time_ns, json.dumps(message).encode(), time_ns)
    return len(poses)


def _vector(values) -> dict:
    x, y, z = (float(v) for v in values)
    return {"x": x, "y": y, "z": z}


def _quaternion(wxyz) -> dict:
    w, x, y, z = (float(v) for v in wxyz)
    return {"x": x, "y": y, "z": z, "w": w}


def _pose(position, wxyz) -> dict:
    return {"position": _vector(position), "orientation": _quaternion(wxyz)}


def _entity(entity_id: str, frame: str, **primitives) -> dict:
    entity = {
        "timestamp": {"sec": 0, "nsec": 0},
        "frame_id": frame,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": True,
        "metadata": [],
    }
    for kind in _PRIMITIVE_KINDS:
        entity[kind] = primitives.get(kind, [])
    return entity


def _scene_update(obj: ObjectInstance, hand) -> dict:
    """The object's parts and the hand's (the backend's) collision primitives, each in its body's frame."""
    from ugg.hand.rotations import quaternion_to_matrix

    identity = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    triangles = [
        {
            "pose": _pose(*identity),
            "points": [_vector(vertices[i]) for face in faces for i in face],
            "color": _OBJECT_COLOR,
            "colors": [],
            "indices": [],
        }
        for vertices, faces in obj.parts
    ]
    entities = [_entity(OBJECT_FRAME, OBJECT_FRAME, triangles=triangles)]
    by_link: dict[str, dict[str, list]] = {}
    for primitive in hand.description.primitives:
        shapes = by_link.setdefault(hand.link_names[primitive.link], {"cubes": [], "cylinders": [], "spheres": []})
        if primitive.kind == "mesh":  # a convex mesh (the LEAP Hand's tips): its hull as triangles
            shapes.setdefault("triangles", []).append({
                "pose": _pose(primitive.pos, primitive.quat),
                "points": [_vector(primitive.vertices[i]) for face in primitive.faces for i in face],
                "color": _HAND_COLOR,
                "colors": [],
                "indices": [],
            })
            continue
        if primitive.kind == "box":
            shapes["cubes"].append({"pose": _pose(primitive.pos, primitive.quat), "size": _vector(2 * primitive.size),
                                    "color": _HAND_COLOR})
            continue
        radius, half_length = primitive.size
        axis = quaternion_to_matrix(primitive.quat)[:, 2]
        shapes["cylinders"].append({
            "pose": _pose(primitive.pos, primitive.quat),
            "size": _vector([2 * radius, 2 * radius, 2 * half_length]),
            "bottom_scale": 1.0,
            "top_scale": 1.0,
            "color": _HAND_COLOR,
        })
        for end in (-1.0, 1.0):
            shapes["spheres"].append({
                "pose": _pose(primitive.pos + end * half_length * axis, primitive.quat),
                "size": _vector([2 * radius] * 3),
                "color": _HAND_COLOR,
            })
    entities += [_entity(link, link, **shapes) for link, shapes in by_link.items()]
    return {"deletions": [], "entities": entities}


# --------------------------------------------------------------------------- Foxglove JSON schemas
# The parts of Foxglove's published schemas (foxglove.SceneUpdate, foxglove.FrameTransform) that
# these messages use, built from their building blocks rather than pasted in.

_PRIMITIVE_KINDS = ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models")


def _object(title: str | None, properties: dict, required=None) -> dict:
    schema = {"type": "object", "properties": properties, "required": list(required or properties)}
    if title:
        schema["title"] = title
    return schema


def _numbers(title: str, names: str) -> dict:
    return _object(title, {name: {"type": "number"} for name in names})


_TIME = _object("time", {"sec": {"type": "integer", "minimum": 0},
                         "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}})
_DURATION = _object("duration", {"sec": {"type": "integer"},
                                 "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}})
_VECTOR3 = _numbers("foxglove.Vector3", "xyz")
_QUATERNION = _numbers("foxglove.Quaternion", "xyzw")
_COLOR = _numbers("foxglove.Color", "rgba")
_POSE = _object("foxglove.Pose", {"position": _VECTOR3, "orientation": _QUATERNION})


def _array(items: dict) -> dict:
    return {"type": "array", "items": items}


_PRIMITIVES = {
    "cubes": _object("foxglove.CubePrimitive", {"pose": _POSE, "size": _VECTOR3, "color": _COLOR}),
    "spheres": _object("foxglove.SpherePrimitive", {"pose": _POSE, "size": _VECTOR3, "color": _COLOR}),
    "cylinders": _object(
        "foxglove.CylinderPrimitive",
        {"pose": _POSE, "size": _VECTOR3, "bottom_scale": {"type": "number"}, "top_scale": {"type": "number"},
         "color": _COLOR},
    ),
    "triangles": _object(
        "foxglove.TriangleListPrimitive",
        {"pose": _POSE, "points": _array(_numbers("foxglove.Point3", "xyz")), "color": _COLOR,
         "colors": _array(_COLOR), "indices": _array({"type": "integer", "minimum": 0})},
    ),
}

SCENE_UPDATE_SCHEMA = _object(
    "foxglove.SceneUpdate",
    {
        "deletions": _array(_object("foxglove.SceneEntityDeletion",
                                    {"timestamp": _TIME, "type": {"type": "integer"}, "id": {"type": "string"}})),
        "entities": _array(
            _object(
                "foxglove.SceneEntity",
                {
                    "timestamp": _TIME,
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": _DURATION,
                    "frame_locked": {"type": "boolean"},
                    "metadata": _array(_object("foxglove.KeyValuePair", {"key": {"type": "string"},
                                                                        "value": {"type": "string"}})),
                    # Kinds this recorder never writes are left open (always empty arrays here).
                    **{kind: _array(_PRIMITIVES.get(kind, {"type": "object"})) for kind in _PRIMITIVE_KINDS},
                },
            )
        ),
    },
)

FRAME_TRANSFORM_SCHEMA = _object(
    "foxglove.FrameTransform",
    {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _VECTOR3,
        "rotation": _QUATERNION,
    },
)
