"""The ShadowHand (``shadow``, the default): the MJCF shipped as package data of ``gymnasium_robotics``.

Which file is read, and why: ``robot.xml`` holds the bodies and ``shared.xml``
the default classes, but neither declares the compiler settings that give
their numbers a meaning (``angle="radian"``, ``meshdir``); those live only in
the scene files that include them. The hand is therefore read from the reach
scene (``hand/reach.xml``), and rooted at the ``robot0:palm`` body,
DexGraspNet's root, so its grasps import directly; the two wrist joints lie
above the palm and are held at 0.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path


from ugg.hand.description import ParseSpec
from ugg.hand.registry import HandSpec, register_hand

#: The 22 finger joints in the order of the pose vector (DESIGN §3), as the MJCF names them.
SHADOW_JOINT_NAMES: tuple[str, ...] = tuple(
    f"robot0:{name}"
    for name in (
        "FFJ3", "FFJ2", "FFJ1", "FFJ0",
        "MFJ3", "MFJ2", "MFJ1", "MFJ0",
        "RFJ3", "RFJ2", "RFJ1", "RFJ0",
        "LFJ4", "LFJ3", "LFJ2", "LFJ1", "LFJ0",
        "THJ4", "THJ3", "THJ2", "THJ1", "THJ0",
    )
)


def hand_asset_dir() -> Path:
    """The ``envs/assets`` folder of the installed ``gymnasium_robotics``.

    Found from the package's import spec rather than by importing it:
    ``import gymnasium_robotics`` registers every environment and imports
    MuJoCo (a quarter of a second and a printed warning in every worker),
    which a kinematics module has no need for.
    """
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError(
            "gymnasium_robotics is not installed; the ShadowHand model is read from its package data"
        )
    assets = Path(next(iter(spec.submodule_search_locations))) / "envs" / "assets"
    if not (assets / "hand" / "robot.xml").is_file():
        raise FileNotFoundError(f"no ShadowHand MJCF under {assets / 'hand'}")
    return assets


@register_hand("shadow")
class ShadowHand(HandSpec):
    """22 finger joints; collision geometry: the ``robot0:DC_Hand`` capsules and boxes (18 on 17 of 23 links)."""

    parse = ParseSpec(
        root_body="robot0:palm",
        collision_classes=("robot0:DC_Hand",),
        visual_classes=("robot0:D_Vizual",),
        joint_names=SHADOW_JOINT_NAMES,
    )
    #: Fingers flex about +x, turning +z towards -y; the thumb's two distal joints turn about +y
    #: with negative angles, towards -x. DexGraspNet's ShadowHand contact candidates lie on these sides.
    palmar_directions = {
        **{
            f"robot0:{finger}{phalanx}": (0.0, -1.0, 0.0)
            for finger in ("ff", "mf", "rf", "lf")
            for phalanx in ("proximal", "middle", "distal")
        },
        **{f"robot0:th{phalanx}": (-1.0, 0.0, 0.0) for phalanx in ("proximal", "middle", "distal")},
    }
    #: The palm's boxes and the little-finger metacarpal: the side the fingers close towards.
    palm_direction = (0.0, -1.0, 0.0)
    fingertip_links = tuple(f"robot0:{finger}distal" for finger in ("ff", "mf", "rf", "lf", "th"))
    #: DexGraspNet's ShadowHand prior: fingers slightly curled at the middle joint, thumb rotated
    #: towards the palm.
    open_pose = {
        "robot0:FFJ3": 0.1, "robot0:FFJ1": 0.6,
        "robot0:MFJ1": 0.6,
        "robot0:RFJ3": -0.1, "robot0:RFJ1": 0.6,
        "robot0:LFJ3": -0.2, "robot0:LFJ1": 0.6,
        "robot0:THJ3": 1.2, "robot0:THJ1": -0.2,
    }
    #: Palm frame -> the seed's approach frame (+z the approach direction): a -60° turn about the
    #: palm's x axis, so the approach axis lies between the palm normal (-y, 30° away) and the
    #: fingers (+z, 60° away), DexGraspNet's choice.
    @classmethod
    def palm_in_approach_frame(cls):
        import numpy as np
        from scipy.spatial.transform import Rotation

        return Rotation.from_euler("x", -np.pi / 3).as_matrix()
    urdf_name = "shadowhand"

    @classmethod
    def mjcf_path(cls) -> Path:
        return hand_asset_dir() / "hand" / "reach.xml"
