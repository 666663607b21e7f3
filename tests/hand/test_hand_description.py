"""The MJCF parser: structure of the hand, compiler settings honoured, unsupported input refused."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from ugg.hand.description import (
    JOINT_LOWER,
    JOINT_NAMES,
    JOINT_UPPER,
    LINK_NAMES,
    MJCF_DIGEST,
    hand_description,
    parse_hand,
    scene_path,
)


def test_links_joints_and_primitives():
    description = hand_description()
    assert LINK_NAMES[0] == "robot0:palm" and len(LINK_NAMES) == 23
    assert description.joint_names == JOINT_NAMES
    # Link k + 1 carries joint k: FFJ3 turns the first-finger knuckle.
    assert LINK_NAMES[1] == "robot0:ffknuckle" and description.links[1].joint.name == "robot0:FFJ3"
    kinds = {}
    for primitive in description.primitives:
        kinds.setdefault(primitive.kind, set()).add(LINK_NAMES[primitive.link])
    assert kinds["box"] == {"robot0:palm", "robot0:lfmetacarpal"}
    assert len(kinds["capsule"]) == 15 and all(
        name.endswith(("proximal", "middle", "distal")) for name in kinds["capsule"]
    )
    assert len(description.primitives) == 18
    assert np.all(JOINT_LOWER < JOINT_UPPER)


def copy_scene(tmp_path: Path) -> Path:
    """A private copy of the hand's MJCF files, to edit."""
    folder = tmp_path / "hand"
    folder.mkdir()
    for path in hand_description().source_files:
        shutil.copy(path, folder / path.name)
    return folder / scene_path().name


def edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new))


def test_identical_copy_has_the_same_digest(tmp_path):
    assert parse_hand(copy_scene(tmp_path)).digest == MJCF_DIGEST


def test_compiler_angle_unit_is_honoured(tmp_path):
    scene = copy_scene(tmp_path)
    edit(scene, 'angle="radian"', 'angle="degree"')
    in_degrees = parse_hand(scene)
    limits = np.array([(link.joint.lower, link.joint.upper) for link in in_degrees.links[1:]])
    np.testing.assert_allclose(limits[:, 0], JOINT_LOWER * math.pi / 180)
    np.testing.assert_allclose(limits[:, 1], JOINT_UPPER * math.pi / 180)
    thumb_base = in_degrees.links[LINK_NAMES.index("robot0:thbase")]
    np.testing.assert_allclose(2 * math.acos(thumb_base.quat[0]), 0.785 * math.pi / 180)
    assert in_degrees.digest != MJCF_DIGEST


def test_unsupported_orientation_is_refused(tmp_path):
    scene = copy_scene(tmp_path)
    edit(scene.parent / "robot.xml", 'axisangle="0 1 0 0.785"', 'euler="0 0.785 0"')
    with pytest.raises(ValueError, match="euler"):
        parse_hand(scene)


def test_joint_order_differing_from_the_convention_is_refused(tmp_path):
    scene = copy_scene(tmp_path)
    robot = scene.parent / "robot.xml"
    edit(robot, 'name="robot0:FFJ3"', 'name="robot0:SWAP"')
    edit(robot, 'name="robot0:FFJ2"', 'name="robot0:FFJ3"')
    edit(robot, 'name="robot0:SWAP"', 'name="robot0:FFJ2"')
    with pytest.raises(ValueError, match="JOINT_NAMES"):
        parse_hand(scene)
