"""The registry of hands: a hand registers itself once, by id, and is parsed from its MJCF on first use.

A hand is a :class:`HandSpec` subclass (what is particular to it: where its
MJCF is, which default classes collide, the joint order, the palmar side of its
links, its fingertips, the seed's open pose) registered with
``@register_hand("id")`` (ManiSkill3's pattern). ``get_hand("id")`` parses the
MJCF once per process and returns a :class:`Hand`: the parsed description, the
spec's facts and the arrays every consumer needs (joint limits, dynamics),
with a content digest of the files it was read from. Hands are passed, never
implied: no module holds a hand at import time.

The built-in hands (``ugg.hand.hands``: ``shadow``, the default, and ``leap``)
register when the registry is first asked for a hand; their modules are cheap
to import (no parsing, no torch). Adding a hand is one asset folder and one
registration: docs/adding-a-hand.md.
"""

from __future__ import annotations

import importlib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from ugg.conventions import N_ROT6D, N_TRANSLATION
from ugg.errors import BadInput, UnknownName
from ugg.hand.description import HandDescription, ParseSpec, parse_hand

#: The hand of every command, table row and checkpoint that names none (today's behaviour).
DEFAULT_HAND = "shadow"

_ID = re.compile(r"^[a-z][a-z0-9_-]{0,31}$")
_SPECS: dict[str, type[HandSpec]] = {}
_HANDS: dict[str, Hand] = {}
_BUILTINS_LOADED = False


class HandSpec:
    """What one hand is, beyond its MJCF. Subclass it, set the class attributes, register it.

    ``parse``: how to read the MJCF (``ugg.hand.description.ParseSpec``).
    ``palmar_directions``: link name -> the outward direction (link frame) of the
    side of that link that grasps, the side a finger flexes towards; the seed's
    contact candidates lie on these sides, and the keypoints carry them.
    ``palm_direction``: the same for the root (palm) and every link not listed.
    ``fingertip_links``: the links whose far end is a fingertip, in keypoint order.
    ``open_pose``: joint name -> angle (rad) of the seed's open hand (0 for joints not listed).
    ``palm_in_approach_frame()``: (3, 3) rotation from the palm frame to the seed's approach
    frame, whose +z is the direction the palm approaches the object along.
    ``urdf_name``: the simulator export's robot and file name.
    """

    parse: ClassVar[ParseSpec]
    palmar_directions: ClassVar[dict[str, tuple[float, float, float]]]
    palm_direction: ClassVar[tuple[float, float, float]]
    fingertip_links: ClassVar[tuple[str, ...]]
    open_pose: ClassVar[dict[str, float]] = {}
    urdf_name: ClassVar[str]

    @classmethod
    def mjcf_path(cls) -> Path:
        """The MJCF file the hand is parsed from."""
        raise NotImplementedError

    @classmethod
    def palm_in_approach_frame(cls) -> np.ndarray:
        raise NotImplementedError


def register_hand(hand_id: str):
    """Class decorator: register a :class:`HandSpec` subclass under ``hand_id`` (once)."""

    def register(spec: type[HandSpec]) -> type[HandSpec]:
        if not _ID.match(hand_id):
            raise BadInput(f"hand id {hand_id!r}: lowercase letters, digits, '-' or '_', starting with a letter")
        if not (isinstance(spec, type) and issubclass(spec, HandSpec)):
            raise TypeError(f"hand {hand_id!r}: register a HandSpec subclass, got {spec!r}")
        if hand_id in _SPECS and _SPECS[hand_id] is not spec:
            raise BadInput(f"hand {hand_id!r} is already registered ({_SPECS[hand_id].__qualname__})")
        _SPECS[hand_id] = spec
        return spec

    return register


def _load_builtins() -> None:
    global _BUILTINS_LOADED
    if not _BUILTINS_LOADED:
        _BUILTINS_LOADED = True
        importlib.import_module("ugg.hand.hands")


def hand_ids() -> tuple[str, ...]:
    """The registered hand ids, the default first."""
    _load_builtins()
    return tuple(sorted(_SPECS, key=lambda name: (name != DEFAULT_HAND, name)))


def _read_only(values) -> np.ndarray:
    array = np.array(values, dtype=np.float64)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Hand:
    """A registered hand, parsed: compare and hash by identity (one instance per id and process).

    ``joint_names`` are the pose vector's joint order (the MJCF's document order
    under the root); ``joint_lower``/``joint_upper`` (rad), ``joint_armature``
    (kg m²), ``joint_damping`` (N m s/rad) and ``joint_frictionloss`` (N m) are
    read-only arrays in that order. ``digest`` is the sha256 of every file the
    hand was read from (MJCF and collision meshes).
    """

    id: str
    spec: type[HandSpec]
    description: HandDescription
    joint_names: tuple[str, ...] = field(init=False)
    link_names: tuple[str, ...] = field(init=False)
    joint_lower: np.ndarray = field(init=False)
    joint_upper: np.ndarray = field(init=False)
    joint_armature: np.ndarray = field(init=False)
    joint_damping: np.ndarray = field(init=False)
    joint_frictionloss: np.ndarray = field(init=False)

    def __post_init__(self):
        joints = [link.joint for link in self.description.links[1:]]
        values = {
            "joint_names": tuple(joint.name for joint in joints),
            "link_names": self.description.link_names,
            "joint_lower": _read_only([joint.lower for joint in joints]),
            "joint_upper": _read_only([joint.upper for joint in joints]),
            "joint_armature": _read_only([joint.armature for joint in joints]),
            "joint_damping": _read_only([joint.damping for joint in joints]),
            "joint_frictionloss": _read_only([joint.frictionloss for joint in joints]),
        }
        for name, value in values.items():
            object.__setattr__(self, name, value)
        unknown = (set(self.spec.palmar_directions) | set(self.spec.fingertip_links)) - set(self.link_names)
        if unknown:
            raise BadInput(f"hand {self.id!r}: palmar directions or fingertips name unknown links {sorted(unknown)}")
        unknown = set(self.spec.open_pose) - set(self.joint_names)
        if unknown:
            raise BadInput(f"hand {self.id!r}: open pose names unknown joints {sorted(unknown)}")

    @property
    def digest(self) -> str:
        return self.description.digest

    @property
    def open_joints(self) -> np.ndarray:
        """The seed's open pose (n_joints,) in joint order, radians (0 for joints the spec leaves out)."""
        return np.array([self.spec.open_pose.get(name, 0.0) for name in self.joint_names])

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def pose_dim(self) -> int:
        """Width of the hand pose vector: translation (3) | rot6d (6) | the joints."""
        return N_TRANSLATION + N_ROT6D + self.n_joints

    @property
    def identity(self) -> dict[str, str]:
        """What rows, rounds and checkpoints record of the hand: its id and MJCF digest (16 hex)."""
        return {"id": self.id, "digest": self.digest[:16]}

    def __repr__(self) -> str:
        return f"Hand({self.id!r}, {self.n_joints} joints, digest {self.digest[:16]})"


def get_hand(hand: str | Hand) -> Hand:
    """The registered hand ``hand`` (an id), parsed once per process; a :class:`Hand` is returned as is.

    An unknown id raises ``KeyError`` with one line naming the known ones.
    """
    if isinstance(hand, Hand):
        return hand
    _load_builtins()
    if hand not in _HANDS:
        if hand not in _SPECS:
            raise UnknownName(f"unknown hand {hand!r}; known: {', '.join(hand_ids())}")
        spec = _SPECS[hand]
        _HANDS[hand] = Hand(hand, spec, parse_hand(spec.mjcf_path(), spec.parse))
    return _HANDS[hand]


def check_hand_id(hand_id: str) -> str:
    """``hand_id`` when it is registered (no parsing), else ``KeyError`` naming the known ones."""
    _load_builtins()
    if hand_id not in _SPECS:
        raise UnknownName(f"unknown hand {hand_id!r}; known: {', '.join(hand_ids())}")
    return hand_id


def describe_mismatch(what: str, recorded: dict | None, hand: Hand) -> str | None:
    """One line saying that ``what`` was made for another hand than ``hand``, or ``None`` when it was not.

    ``recorded`` is a recorded hand identity (``Hand.identity``); ``None`` stands for
    data made before hands were recorded: the default hand.
    """
    recorded = recorded or {"id": DEFAULT_HAND}
    if recorded.get("id") != hand.id:
        return f"{what} is for hand {recorded.get('id')!r}, not {hand.id!r}"
    if recorded.get("digest") not in (None, hand.digest[:16]):
        return f"{what} is for hand {hand.id!r} with MJCF digest {recorded['digest']}, this one has {hand.digest[:16]}"
    return None
