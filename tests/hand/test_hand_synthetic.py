"""A third hand is one asset folder and one registration: a two-finger gripper made here, registered,
checked against MuJoCo, optimised by the seed and labelled in SAPIEN and PyBullet."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from ugg.hand.description import ParseSpec
from ugg.hand.kinematics import forward_kinematics
from ugg.hand.registry import HandSpec, get_hand, register_hand

mujoco = pytest.importorskip("mujoco")

#: Two fingers of two hinges on a box palm: capsule phalanges, box and convex-mesh tips.
TWO_FINGER_MJCF = """<mujoco model="two_finger">
  <compiler angle="radian" meshdir="assets"/>
  <asset><mesh name="tip" file="tip.obj"/></asset>
  <default>
    <joint damping="0.05" armature="0.002" limited="true" range="-0.3 1.6"/>
    <default class="col"><geom contype="1" conaffinity="1"/></default>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0.2" quat="0.7071068 0 0.7071068 0">
      <inertial pos="0 0 0" mass="0.2" diaginertia="1e-4 1e-4 1e-4"/>
      <geom class="col" type="box" size="0.03 0.04 0.01"/>
      <body name="left_1" pos="0 0.03 0.01">
        <inertial pos="0 0 0.02" mass="0.02" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="left_1" axis="1 0 0"/>
        <geom class="col" type="capsule" size="0.008 0.02" pos="0 0 0.02"/>
        <body name="left_2" pos="0 0 0.04">
          <inertial pos="0 0 0.015" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
          <joint name="left_2" axis="1 0 0"/>
          <geom class="col" type="box" size="0.008 0.008 0.015" pos="0 0 0.015"/>
          <geom class="col" type="mesh" mesh="tip" pos="0 0 0.03"/>
        </body>
      </body>
      <body name="right_1" pos="0 -0.03 0.01">
        <inertial pos="0 0 0.02" mass="0.02" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="right_1" axis="-1 0 0"/>
        <geom class="col" type="capsule" size="0.008 0.02" pos="0 0 0.02"/>
        <body name="right_2" pos="0 0 0.04">
          <inertial pos="0 0 0.015" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
          <joint name="right_2" axis="-1 0 0"/>
          <geom class="col" type="capsule" size="0.008 0.015" pos="0 0 0.015"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

#: A convex tip: an octahedron.
TIP_OBJ = "\n".join(
    [f"v {x} {y} {z}" for x, y, z in
     [(0.008, 0, 0), (-0.008, 0, 0), (0, 0.008, 0), (0, -0.008, 0), (0, 0, 0.01), (0, 0, -0.002)]]
    + [f"f {a} {b} {c}" for a, b, c in
       [(1, 3, 5), (3, 2, 5), (2, 4, 5), (4, 1, 5), (3, 1, 6), (2, 3, 6), (4, 2, 6), (1, 4, 6)]]
) + "\n"


@pytest.fixture(scope="module")
def two_finger(tmp_path_factory):
    folder = tmp_path_factory.mktemp("two-finger")
    (folder / "assets").mkdir()
    (folder / "two_finger.xml").write_text(TWO_FINGER_MJCF)
    (folder / "assets" / "tip.obj").write_text(TIP_OBJ)

    @register_hand("test-two-finger")
    class TwoFinger(HandSpec):
        parse = ParseSpec(root_body="base", collision_classes=("col",))
        # Left flexes about +x (turning +z towards -y), right about -x (towards +y): they close on each other.
        palmar_directions = {"left_1": (0.0, -1.0, 0.0), "left_2": (0.0, -1.0, 0.0),
                             "right_1": (0.0, 1.0, 0.0), "right_2": (0.0, 1.0, 0.0)}
        palm_direction = (0.0, 0.0, 1.0)
        fingertip_links = ("left_2", "right_2")
        open_pose = {"left_1": 0.2, "right_1": 0.2}
        urdf_name = "test-two-finger"

        @classmethod
        def mjcf_path(cls) -> Path:
            return folder / "two_finger.xml"

        @classmethod
        def palm_in_approach_frame(cls):
            return np.eye(3)  # approach along the palm's +z, between the fingers

    return get_hand("test-two-finger")


def test_the_registered_hand_is_parsed_from_its_folder(two_finger):
    assert two_finger.joint_names == ("left_1", "left_2", "right_1", "right_2") and two_finger.pose_dim == 13
    assert [p.kind for p in two_finger.description.primitives] == ["box", "capsule", "box", "mesh", "capsule", "capsule"]
    np.testing.assert_array_equal(two_finger.joint_armature, 0.002)
    model = mujoco.MjModel.from_xml_path(str(two_finger.spec.mjcf_path()))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    joints = rng.uniform(two_finger.joint_lower, two_finger.joint_upper, (20, 4))
    pose = np.concatenate([np.zeros((20, 3)), np.tile([1, 0, 0, 0, 1, 0], (20, 1)), joints], 1)
    frames = forward_kinematics(two_finger, torch.from_numpy(pose))
    bodies = [model.body(name).id for name in two_finger.link_names]
    for index in range(20):
        data.qpos[:] = joints[index]
        mujoco.mj_kinematics(model, data)
        root_rotation, root_position = data.xmat[bodies[0]].reshape(3, 3), data.xpos[bodies[0]]
        expected = (data.xpos[bodies] - root_position) @ root_rotation
        np.testing.assert_allclose(frames.translation[index].numpy(), expected, atol=1e-9)


def test_the_seed_optimises_and_both_simulators_label_its_candidates(two_finger):
    from tests.seed.objects import box_object
    from ugg.seed.generator import SeedGenerator
    from ugg.seed.params import SeedParams
    from workers.trials import make_backend

    obj = box_object(scale=0.04, extents=(0.6, 0.6, 0.6))
    candidates = SeedGenerator(SeedParams(iterations=30, batch_size=2), hand="test-two-finger").sample(obj, 2, seed=0)
    assert candidates.hand_poses.shape == (2, 13) and np.isfinite(candidates.hand_poses).all()
    for engine in ("sapien", "pybullet"):
        labels = make_backend(engine, hand="test-two-finger").run(obj, candidates.hand_poses)
        assert labels.status == ("ok", "ok"), (engine, labels.status)
        assert labels.squeezed_qpos.shape == (2, 4) and np.isfinite(labels.max_penetration_m).all()
