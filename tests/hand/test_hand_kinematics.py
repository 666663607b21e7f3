"""Forward kinematics against MuJoCo's own, on the same MJCF scene."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from ugg.hand.kinematics import forward_kinematics, link_frames_in_palm, split_pose
from ugg.hand.rotations import matrix_to_rot6d, quaternion_to_matrix
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

MOUNT = "robot0:hand mount"


def random_poses(rng: np.random.Generator, count: int) -> np.ndarray:
    """Poses (count, 31) with joints uniform within limits and random palm placements."""

    rotation = Rotation.random(count, random_state=rng).as_matrix()
    return np.concatenate(
        [rng.uniform(-0.3, 0.3, (count, 3)), matrix_to_rot6d(rotation), rng.uniform(SHADOW.joint_lower, SHADOW.joint_upper, (count, 22))],
        axis=1,
    )


@pytest.fixture(scope="module")
def mujoco_hand():
    mujoco = pytest.importorskip("mujoco")
    model = mujoco.MjModel.from_xml_path(str(SHADOW.spec.mjcf_path()))
    return mujoco, model, mujoco.MjData(model)


def test_joint_limits_are_the_files(mujoco_hand):
    _mujoco, model, _ = mujoco_hand

    file_limits = np.array([model.jnt_range[model.joint(name).id] for name in SHADOW.joint_names])
    np.testing.assert_array_equal(SHADOW.joint_lower, file_limits[:, 0])
    np.testing.assert_array_equal(SHADOW.joint_upper, file_limits[:, 1])


def test_fk_agrees_with_mujoco_for_200_configurations(mujoco_hand):
    mujoco, model, data = mujoco_hand
    mount, palm = model.body(MOUNT).id, model.body("robot0:palm").id
    bodies = [model.body(name).id for name in SHADOW.link_names]
    qpos_address = [model.joint(name).qposadr[0] for name in SHADOW.joint_names]

    # Palm in the mount's frame with the wrist joints at 0 (mount at the origin).
    model.body_pos[mount], model.body_quat[mount] = 0, (1, 0, 0, 0)
    data.qpos[:] = 0
    mujoco.mj_kinematics(model, data)
    mount_to_palm = np.eye(4)
    mount_to_palm[:3, :3], mount_to_palm[:3, 3] = data.xmat[palm].reshape(3, 3), data.xpos[palm]
    palm_to_mount = np.linalg.inv(mount_to_palm)

    poses = random_poses(np.random.default_rng(0), 200)
    frames = forward_kinematics(SHADOW, torch.from_numpy(poses))
    worst_position = worst_angle = 0.0
    for index, pose in enumerate(poses):
        # Move the mount so that MuJoCo's palm lands on the pose's root.
        root = np.eye(4)
        root[:3, :3], root[:3, 3] = split_pose(SHADOW, torch.from_numpy(pose))[1].numpy(), pose[:3]
        mount_pose = root @ palm_to_mount
        model.body_pos[mount] = mount_pose[:3, 3]
        model.body_quat[mount] = Rotation.from_matrix(mount_pose[:3, :3]).as_quat(scalar_first=True)
        data.qpos[:] = 0
        data.qpos[qpos_address] = pose[9:]
        mujoco.mj_kinematics(model, data)
        position_error = np.abs(frames.translation[index].numpy() - data.xpos[bodies]).max()
        mujoco_rotation = data.xmat[bodies].reshape(-1, 3, 3)
        angle_error = Rotation.from_matrix(
            np.swapaxes(frames.rotation[index].numpy(), 1, 2) @ mujoco_rotation
        ).magnitude().max()
        worst_position, worst_angle = max(worst_position, position_error), max(worst_angle, angle_error)
    assert worst_position < 1e-5
    assert worst_angle < 1e-5


def test_float32_agrees_with_float64():
    poses = torch.from_numpy(random_poses(np.random.default_rng(1), 64))
    single, double = forward_kinematics(SHADOW, poses.float()), forward_kinematics(SHADOW, poses)
    assert single.translation.dtype == torch.float32 and single.rotation.dtype == torch.float32
    assert (single.translation.double() - double.translation).abs().max() < 1e-5
    assert (single.rotation.double() - double.rotation).abs().max() < 1e-5


def test_output_shapes_and_palm_is_the_root():
    poses = torch.from_numpy(random_poses(np.random.default_rng(2), 5))
    frames = forward_kinematics(SHADOW, poses)
    assert frames.rotation.shape == (5, len(SHADOW.link_names), 3, 3)
    assert frames.translation.shape == (5, len(SHADOW.link_names), 3)
    torch.testing.assert_close(frames.translation[:, 0], poses[:, :3])
    torch.testing.assert_close(frames.rotation[:, 0], split_pose(SHADOW, poses)[1])
    palm_frames = link_frames_in_palm(SHADOW, poses[:, 9:])
    torch.testing.assert_close(palm_frames.rotation[:, 0], torch.eye(3, dtype=torch.float64).expand(5, 3, 3))


def test_fk_is_differentiable():
    pose = torch.from_numpy(random_poses(np.random.default_rng(3), 2)).requires_grad_()
    assert torch.autograd.gradcheck(lambda p: forward_kinematics(SHADOW, p).translation, (pose,), fast_mode=True)


def test_rejects_a_wrong_pose_width():
    with pytest.raises(ValueError, match="31"):
        forward_kinematics(SHADOW, torch.zeros(2, 30))


def test_identity_rotation_layout_is_two_columns():
    # rot6d (1, 0, 0, 0, 1, 0) is the identity: the first two columns of I.
    pose = torch.zeros(1, 31, dtype=torch.float64)
    pose[0, 3], pose[0, 7] = 1, 1
    torch.testing.assert_close(split_pose(SHADOW, pose)[1][0], torch.eye(3, dtype=torch.float64))
    rotated = torch.as_tensor(quaternion_to_matrix(np.array([np.cos(0.3), 0, 0, np.sin(0.3)])))
    pose[0, 3:9] = torch.cat([rotated[:, 0], rotated[:, 1]])
    torch.testing.assert_close(split_pose(SHADOW, pose)[1][0], rotated)
