"""The LEAP Hand (``leap``; Shaw, Agarwal, Pathak, RSS 2023), right hand, from MuJoCo Menagerie (MIT).

Vendored in ``ugg/hand/assets/leap`` (``SOURCE.md`` names the repository, commit
and paths; ``LICENSE`` is the model's). 16 joints, four fingers of four joints
(index, middle, ring: ``mcp`` ``rot`` ``pip`` ``dip``; thumb: ``cmc`` ``axl``
``mcp`` ``ipl``), in the MJCF's order. Collision geometry: the boxes of the
``collision`` class and the convex fingertip meshes of the ``tip`` and
``thumb_tip`` classes; the visual meshes are not vendored. The hand is rooted
at its ``palm`` body.
"""

from __future__ import annotations

from pathlib import Path


from ugg.hand.description import ParseSpec
from ugg.hand.registry import HandSpec, register_hand

ASSET_DIR = Path(__file__).resolve().parent.parent / "assets" / "leap"


@register_hand("leap")
class LeapHand(HandSpec):
    """The LEAP Hand: 16 joints, boxes and two convex tip meshes (four tips)."""

    parse = ParseSpec(root_body="palm", collision_classes=("collision", "tip", "thumb_tip"))
    #: The side each phalanx flexes towards, in its own frame: at the zero pose the fingers lie
    #: along the palm's +x and flex towards its -z (the palm's grasping side); the thumb's two
    #: distal links flex towards the palm's +x (the fingers). Derived from the joint axes and
    #: checked in tests/hand/test_hands.py. The knuckle blocks (``*_bs``, ``th_mp``) carry none.
    palmar_directions = {
        **{f"{finger}_px": (0.0, 0.0, -1.0) for finger in ("if", "mf", "rf")},
        **{f"{finger}_{link}": (-1.0, 0.0, 0.0) for finger in ("if", "mf", "rf") for link in ("md", "ds")},
        "th_px": (1.0, 0.0, 0.0),
        "th_ds": (-1.0, 0.0, 0.0),
    }
    palm_direction = (0.0, 0.0, -1.0)
    fingertip_links = ("if_ds", "mf_ds", "rf_ds", "th_ds")
    #: Fingers a little curled, the thumb turned towards the palmar side (``th_cmc``) and curled.
    open_pose = {
        **{f"{finger}_{joint}": value for finger in ("if", "mf", "rf") for joint, value in
           (("mcp", 0.2), ("pip", 0.3), ("dip", 0.3))},
        "th_cmc": 1.2, "th_mcp": 0.3, "th_ipl": 0.2,
    }
    #: Palm frame -> the seed's approach frame (+z the approach direction): the approach axis
    #: lies 30 degrees from the palm normal (-z) towards the fingers (+x), as the ShadowHand's does.
    @classmethod
    def palm_in_approach_frame(cls):
        import numpy as np
        from scipy.spatial.transform import Rotation

        return Rotation.from_euler("y", -5 * np.pi / 6).as_matrix()
    urdf_name = "leaphand"

    @classmethod
    def mjcf_path(cls) -> Path:
        return ASSET_DIR / "right_hand.xml"
