"""The MJCF parser: structure of the hand, compiler settings honoured, unsupported input refused."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from ugg.hand.description import parse_hand
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")


def test_links_joints_and_primitives():
    description = SHADOW.description
    assert SHADOW.link_names[0] == "robot0:palm" and len(SHADOW.link_names) == 23
    assert description.joint_names == SHADOW.joint_names
    # Link k + 1 carries joint k: FFJ3 turns the first-finger knuckle.
    assert SHADOW.link_names[1] == "robot0:ffknuckle" and description.links[1].joint.name == "robot0:FFJ3"
    kinds = {}
    for primitive in description.primitives:
        kinds.setdefault(primitive.kind, set()).add(SHADOW.link_names[primitive.link])
    assert kinds["box"] == {"robot0:palm", "robot0:lfmetacarpal"}
    assert len(kinds["capsule"]) == 15 and all(
        name.endswith(("proximal", "middle", "distal")) for name in kinds["capsule"]
    )
    assert len(description.primitives) == 18
    assert np.all(SHADOW.joint_lower < SHADOW.joint_upper)


def copy_scene(tmp_path: Path) -> Path:
    """A private copy of the hand's MJCF files, to edit."""
    folder = tmp_path / "hand"
    folder.mkdir()
    for path in SHADOW.description.source_files:
        shutil.copy(path, folder / path.name)
    return folder / SHADOW.spec.mjcf_path().name


def edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new))


def test_identical_copy_has_the_same_digest(tmp_path):
    assert parse_hand(copy_scene(tmp_path), SHADOW.spec.parse).digest == SHADOW.digest


def test_compiler_angle_unit_is_honoured(tmp_path):
    scene = copy_scene(tmp_path)
    edit(scene, 'angle="radian"', 'angle="degree"')
    in_degrees = parse_hand(scene, SHADOW.spec.parse)
    limits = np.array([(link.joint.lower, link.joint.upper) for link in in_degrees.links[1:]])
    np.testing.assert_allclose(limits[:, 0], SHADOW.joint_lower * math.pi / 180)
    np.testing.assert_allclose(limits[:, 1], SHADOW.joint_upper * math.pi / 180)
    thumb_base = in_degrees.links[SHADOW.link_names.index("robot0:thbase")]
    np.testing.assert_allclose(2 * math.acos(thumb_base.quat[0]), 0.785 * math.pi / 180)
    assert in_degrees.digest != SHADOW.digest


def test_unsupported_orientation_is_refused(tmp_path):
    scene = copy_scene(tmp_path)
    edit(scene.parent / "robot.xml", 'axisangle="0 1 0 0.785"', 'euler="0 0.785 0"')
    with pytest.raises(ValueError, match="euler"):
        parse_hand(scene, SHADOW.spec.parse)


def test_joint_order_differing_from_the_convention_is_refused(tmp_path):
    scene = copy_scene(tmp_path)
    robot = scene.parent / "robot.xml"
    edit(robot, 'name="robot0:FFJ3"', 'name="robot0:SWAP"')
    edit(robot, 'name="robot0:FFJ2"', 'name="robot0:FFJ3"')
    edit(robot, 'name="robot0:SWAP"', 'name="robot0:FFJ2"')
    with pytest.raises(ValueError, match="differ from the expected"):
        parse_hand(scene, SHADOW.spec.parse)
