"""The gravity trial protocols (DESIGN §4) as frozen, versioned dataclasses.

Every number that can change a label is a field, and the whole object is
written as JSON into the ``protocol_params`` column of every labelled row, so a
label always says how it was made. Both backends read the same object; the
engine-specific settings they add on top (PyBullet's ERP, say) are fixed by the
versioned backend id (``pybullet-gravity-v2``) and listed in each backend's
docstring.

Two versions, both selectable by id (:func:`protocol_by_id`, :data:`PROTOCOLS`):

- ``gravity-6dir-v1`` (:class:`GravityProtocolV1`): the first protocol, kept so
  that old rounds can be reproduced and compared bit for bit;
- ``gravity-6dir-v2`` (:class:`GravityProtocolV2`, also :data:`GravityProtocol`),
  the default: the hand carries the MJCF's joint armature and PhysX runs more
  position iterations (see the class docstring for why).

Changing a default changes labels: add a version (and backend ids) rather than
editing a value in place.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import ClassVar

from ugg.errors import BadInput, UnknownName

#: Squeeze methods of :func:`ugg.hand.squeeze` this protocol accepts; ``"none"`` skips the squeeze.
SQUEEZE_METHODS: tuple[str, ...] = ("none", "gradient", "dls")


@dataclass(frozen=True)
class MjcfJointDynamics:
    """Which of the MJCF's joint dynamics (``ugg.hand.description.Joint``) the simulated hand carries."""

    armature: bool = False
    damping: bool = False


@dataclass(frozen=True)
class GravityProtocolBase:
    """Parameters of the six-direction gravity trial, defaults from DESIGN §4 (``gravity-6dir-v1``).

    Time: each of the ``steps`` control steps of ``dt_s`` is ``substeps`` physics
    steps (Isaac Gym's convention), so the physics runs ``physics_steps`` steps
    of ``physics_dt_s``. Outcome rules (per direction, then per candidate):

    - a direction is *held* when the hand touches the object at the end (some
      hand-object contact with separation ≤ ``contact_distance_m``) and the object
      origin moved less than ``held_displacement_m``;
    - ``success``: max penetration < ``penetration_threshold_m`` and at least one
      direction held (UGG's evaluation);
    - ``success_all6``: max penetration < ``penetration_threshold_m`` and all six
      held (DexGraspNet's label).

    Early stop (``early_stop``): every ``early_stop_every_steps`` physics steps a
    direction ends early when its outcome is certain: the object is out of
    contact, displaced along the gravity direction by at least
    ``held_displacement_m`` and still moving along it (from there it falls
    freely and cannot end within the threshold), or the engine reports the
    slot at rest (PhysX: asleep, so the remaining steps would change nothing).
    The first changes only what is recorded for a fallen direction (its state
    when stopped: displacement, rotation, and contact False even where it would
    later have landed on the hand), never ``dir_held``; the second changes
    nothing at all. Measured on the DexGraspNet sample: identical ``dir_held``,
    ``success`` and ``success_all6``.
    """

    # Squeeze (DESIGN §4, ``ugg.hand.squeeze``): each touching finger link's contact point pushed
    # ``squeeze_depth_m`` into the object by one step on the finger joints; the probe's 5 mm
    # damped-least-squares variant by default, DexGraspNet's is ``"gradient"`` with 1 mm.
    squeeze_method: str = "dls"
    squeeze_depth_m: float = 0.005
    squeeze_damping: float = 1e-4
    squeeze_gradient_gain: float = 1000.0
    squeeze_max_joint_step_rad: float = 0.15
    squeeze_contact_threshold_m: float = 0.002
    squeeze_hand_points: int = 1024
    # Materials.
    friction: float = 3.0
    object_density_kg_m3: float = 500.0
    gravity_m_s2: float = 9.8
    # Time.
    dt_s: float = 1.0 / 60.0
    substeps: int = 2
    steps: int = 100
    # Solver: PhysX TGS iteration counts (PyBullet's solver has its own count, fixed by its
    # backend id). Contact offset 2 mm rather than DexGraspNet's 1 cm: on the DexGraspNet sample
    # the same success labels to 98.6 % and all-six labels to 94.7 % at two thirds of the cost.
    solver_position_iterations: int = 8
    solver_velocity_iterations: int = 0
    contact_offset_m: float = 0.002
    rest_offset_m: float = 0.0
    # Hand joint drives (position targets at the squeezed angles).
    drive_stiffness: float = 1000.0
    drive_damping: float = 0.0
    # Outcome thresholds.
    held_displacement_m: float = 0.02
    penetration_threshold_m: float = 0.005
    contact_distance_m: float = 0.001
    # Early stop of directions whose outcome is certain.
    early_stop: bool = True
    early_stop_every_steps: int = 10

    def __post_init__(self) -> None:
        if self.squeeze_method not in SQUEEZE_METHODS:
            raise BadInput(f"squeeze_method {self.squeeze_method!r}: expected one of {SQUEEZE_METHODS}")
        positive = ("friction", "object_density_kg_m3", "gravity_m_s2", "dt_s", "drive_stiffness",
                    "held_displacement_m", "penetration_threshold_m")
        non_negative = ("squeeze_depth_m", "squeeze_damping", "squeeze_gradient_gain", "squeeze_max_joint_step_rad",
                        "squeeze_contact_threshold_m", "contact_offset_m",
                        "rest_offset_m", "drive_damping", "contact_distance_m", "solver_velocity_iterations")
        at_least_one = ("substeps", "steps", "solver_position_iterations", "early_stop_every_steps",
                        "squeeze_hand_points")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise BadInput(f"{name} must be a positive finite number, got {value!r}")
        for name in non_negative:
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise BadInput(f"{name} must be a non-negative finite number, got {value!r}")
        for name in at_least_one:
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise BadInput(f"{name} must be an integer >= 1, got {value!r}")
        if self.rest_offset_m >= self.contact_offset_m and self.contact_offset_m > 0:
            raise BadInput("rest_offset_m must be smaller than contact_offset_m")

    #: The protocol id of the class: the ``protocol`` column of every row it labels.
    PROTOCOL_ID: ClassVar[str]

    @property
    def id(self) -> str:
        return self.PROTOCOL_ID

    def joint_dynamics(self) -> MjcfJointDynamics:
        """The MJCF joint dynamics the hand carries in this protocol (none before v2)."""
        return MjcfJointDynamics()

    @property
    def physics_dt_s(self) -> float:
        return self.dt_s / self.substeps

    @property
    def physics_steps(self) -> int:
        return self.steps * self.substeps

    def to_dict(self) -> dict:
        """The fields and the protocol id (key ``"id"``)."""
        return {"id": self.PROTOCOL_ID, **dataclasses.asdict(self)}

    def to_json(self) -> str:
        """Canonical JSON (sorted keys): equal protocols give equal strings, the ``protocol_params`` value."""
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> GravityProtocolBase:
        """Inverse of :meth:`to_json` for this class's id; refuses another id and unknown or missing
        fields (:func:`protocol_from_json` picks the class by the id)."""
        data = json.loads(text)
        protocol_id = data.pop("id", None)
        if protocol_id != cls.PROTOCOL_ID:
            raise BadInput(f"protocol id {protocol_id!r}: {cls.__name__} implements {cls.PROTOCOL_ID!r}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown, missing = sorted(set(data) - names), sorted(names - set(data))
        if unknown or missing:
            raise BadInput(f"{cls.PROTOCOL_ID} parameters: unknown {unknown}, missing {missing}")
        return cls(**data)


@dataclass(frozen=True)
class GravityProtocolV1(GravityProtocolBase):
    """``gravity-6dir-v1``: the fields and defaults of :class:`GravityProtocolBase` unchanged.

    Its hand has no joint armature and PhysX runs 8 position iterations: on
    DexGraspNet's grasps (validated in all six directions) 74.7 % hold in all
    six here; v2 is the default since. Kept to reproduce old rounds.
    """

    PROTOCOL_ID: ClassVar[str] = "gravity-6dir-v1"


@dataclass(frozen=True)
class GravityProtocolV2(GravityProtocolBase):
    """``gravity-6dir-v2``, the default: v1 plus the MJCF's joint armature and more TGS position iterations.

    Why (do not drop the armature): v1's all-six failures were push-outs, also at zero gravity,
    because 8-16 g finger links with no joint armature under stiff drives do not settle in 8 TGS iterations.

    The diagnosis on the DexGraspNet sample (benchmarks/README.md): of v1's failed
    directions most ended out of contact within 0.25 s, at gravity 1e-6 as under
    real gravity, growing with scale and initial penetration; thresholds,
    contact-only labelling and friction moved all-six by at most 4 points,
    armature 0.001 kg m² (the MJCF's, ``mjcf_joint_armature``) plus more
    iterations by over 10. The iteration count is the measured sweep's choice,
    and so is the squeeze's smaller joint clip (``squeeze_max_joint_step_rad``
    0.05 rad): where push-outs remain, the squeeze's step drives them, not the
    grasp's initial penetration.
    ``mjcf_joint_damping`` adds the MJCF's passive joint damping (N m s/rad) to
    the drive damping; the MJCF's ``frictionloss`` has no counterpart in either
    engine (PhysX's joint friction is a coefficient on the transmitted force,
    PyBullet's needs the motor the position drive occupies) and is not a field.
    """

    PROTOCOL_ID: ClassVar[str] = "gravity-6dir-v2"

    solver_position_iterations: int = 16
    # A gentler squeeze: each joint moves at most 0.05 rad (v1: 0.15). Measured on the sample with
    # the armature and 16 iterations: all six 88.0 % against 85.5 %, success 96.4 % against 95.2 %,
    # the pushed-off and 10 cm controls unchanged (benchmarks/README.md).
    squeeze_max_joint_step_rad: float = 0.05
    mjcf_joint_armature: bool = True
    mjcf_joint_damping: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("mjcf_joint_armature", "mjcf_joint_damping"):
            if not isinstance(getattr(self, name), bool):
                raise BadInput(f"{name} must be a bool, got {getattr(self, name)!r}")

    def joint_dynamics(self) -> MjcfJointDynamics:
        return MjcfJointDynamics(armature=self.mjcf_joint_armature, damping=self.mjcf_joint_damping)


#: The current protocol (the default of every backend without a version of its own).
GravityProtocol = GravityProtocolV2

#: The protocol id every new round uses unless told otherwise.
PROTOCOL_ID: str = GravityProtocol.PROTOCOL_ID

#: Protocol id -> its class.
PROTOCOLS: dict[str, type[GravityProtocolBase]] = {
    cls.PROTOCOL_ID: cls for cls in (GravityProtocolV1, GravityProtocolV2)
}


def protocol_class(protocol_id: str) -> type[GravityProtocolBase]:
    """The class of ``protocol_id``; ``KeyError`` listing the known ids."""
    if protocol_id not in PROTOCOLS:
        raise UnknownName(f"unknown trial protocol {protocol_id!r}; known: {', '.join(PROTOCOLS)}")
    return PROTOCOLS[protocol_id]


def protocol_by_id(protocol_id: str = PROTOCOL_ID, **changes) -> GravityProtocolBase:
    """The protocol ``protocol_id`` with its defaults, or with ``changes`` to some fields."""
    return protocol_class(protocol_id)(**changes)


def protocol_from_json(text: str) -> GravityProtocolBase:
    """The protocol of a ``protocol_params`` value, of the class its ``"id"`` names."""
    protocol_id = json.loads(text).get("id")
    if protocol_id not in PROTOCOLS:
        raise BadInput(f"protocol id {protocol_id!r}: known ids are {', '.join(PROTOCOLS)}")
    return PROTOCOLS[protocol_id].from_json(text)
