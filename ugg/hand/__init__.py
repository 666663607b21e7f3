"""Hand models: the registry of hands, kinematics, geometry, distances, squeeze and simulator export.

Every function takes the hand (``get_hand("shadow")``, ``get_hand("leap")``, ...) first;
no hand is implied. Importing ``ugg.hand`` is cheap: the names below load their
submodule (and torch) on first access, and no simulator is imported until a loader is called.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "ugg.hand.registry": ("DEFAULT_HAND", "Hand", "HandSpec", "get_hand", "hand_ids", "register_hand"),
    "ugg.hand.description": ("ParseSpec", "parse_hand"),
    "ugg.hand.kinematics": ("LinkFrames", "forward_kinematics", "link_frames_in_palm", "split_pose", "to_palm_frame"),
    "ugg.hand.geometry": (
        "HandPoints",
        "contact_candidates",
        "keypoints",
        "points_in_world",
        "surface_points",
        "visual_mesh",
        "visual_meshes",
    ),
    "ugg.hand.distance": (
        "HandPlacement",
        "anchor_distance",
        "hand_placement",
        "hand_signed_distance",
        "joint_limit_violation",
        "max_penetration",
        "pen_sum",
        "placed_anchor_distance",
        "primitive_signed_distances",
        "self_penetration",
    ),
    "ugg.hand.squeeze": ("Contacts", "SqueezeParams", "find_contacts", "squeeze"),
    "ugg.hand.dexgraspnet": ("read_dexgraspnet_grasps",),
    "ugg.hand.export": ("joint_permutation", "load_in_pybullet", "load_in_sapien", "physics_urdf", "set_pybullet_root_pose"),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    if name not in _MODULE_OF:
        raise AttributeError(f"module 'ugg.hand' has no attribute {name!r}")
    return getattr(importlib.import_module(_MODULE_OF[name]), name)


def __dir__():
    return __all__
