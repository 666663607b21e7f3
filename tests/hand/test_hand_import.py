"""``import ugg.hand`` stays light; its names load their modules on first use."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import ugg.hand
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")


def test_import_pulls_in_no_simulator_nor_torch():
    heavy = ["torch", "sapien", "pybullet", "mujoco", "gymnasium_robotics", "trimesh"]
    script = (
        "import sys, ugg.hand, ugg.hand.description\n"
        f"loaded = [name for name in {heavy!r} if name in sys.modules]\n"
        "assert not loaded, loaded\n"
        "assert len(ugg.hand.get_hand(\"shadow\").joint_names) == 22\n"
    )
    subprocess.run([sys.executable, "-c", script], check=True, cwd=Path(__file__).parents[2])


def test_lazy_names_resolve_and_unknown_names_fail():
    from ugg.hand.kinematics import forward_kinematics

    assert ugg.hand.forward_kinematics is forward_kinematics
    assert set(ugg.hand.__all__) <= set(dir(ugg.hand))
    for name in ugg.hand.__all__:
        assert getattr(ugg.hand, name) is not None
    with pytest.raises(AttributeError):
        _ = ugg.hand.no_such_name
