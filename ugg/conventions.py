"""Project-wide conventions (DESIGN §3): one source of truth for each constant.

Units are metres, radians, kilograms and seconds; frames are right-handed.
Everything about a grasp is expressed in the *scaled object frame*: the mesh
centred on its bounding-box centre, divided by ``NORMALISE_MARGIN`` times its
largest vertex radius, then multiplied by one of ``SCALES``.
"""

from __future__ import annotations

#: Object scales of DexGraspNet and UGG (metres of the unit-sphere radius).
SCALES: tuple[float, ...] = (0.06, 0.08, 0.10, 0.12, 0.15)

#: A normalised mesh fits in a sphere of radius 1 / NORMALISE_MARGIN.
NORMALISE_MARGIN: float = 1.03

#: Surface points per (object, scale).
N_POINTS: int = 2048

#: Contact anchors per grasp (paper eq. 2) and their xyz width.
N_CONTACTS: int = 5

#: Hand pose vector: translation (3) | rot6d (6) | the hand's joints (``Hand.n_joints``: 22 for the
#: ShadowHand, 16 for the LEAP Hand; ``Hand.pose_dim`` is the width). No hand is implied here.
N_TRANSLATION: int = 3
N_ROT6D: int = 6

#: Slices of the pose vector, so no module hard-codes 3:9; the joints run to the end, whatever the hand.
POSE_TRANSLATION = slice(0, N_TRANSLATION)
POSE_ROT6D = slice(N_TRANSLATION, N_TRANSLATION + N_ROT6D)
POSE_JOINTS = slice(N_TRANSLATION + N_ROT6D, None)

#: Gravity directions of the trial protocol, in this order everywhere.
DIRECTION_NAMES: tuple[str, ...] = ("+x", "-x", "+y", "-y", "+z", "-z")
DIRECTIONS: tuple[tuple[float, float, float], ...] = (
    (1.0, 0.0, 0.0),
    (-1.0, 0.0, 0.0),
    (0.0, 1.0, 0.0),
    (0.0, -1.0, 0.0),
    (0.0, 0.0, 1.0),
    (0.0, 0.0, -1.0),
)

#: Model normalisation (paper appendix): translation range mapped to [-1, 1].
TRANSLATION_RANGE_M: float = 0.3

#: Length of the hex digest used for object ids.
OBJECT_ID_HEX: int = 16

#: Scales are stored as float32 and compared at this many decimals: the one key of an (object, scale)
#: pair that the catalogue, the round plan and the dataset reader share.
SCALE_KEY_DECIMALS: int = 6


def scale_key(scale: float) -> float:
    """The comparable form of a scale (metres): float32 storage and user input agree on it."""
    return round(float(scale), SCALE_KEY_DECIMALS)
