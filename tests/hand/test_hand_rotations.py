"""Round trips of every rotation conversion, property-based."""

from __future__ import annotations

import numpy as np
import torch
import transforms3d
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ugg.hand.rotations import (
    euler_sxyz_to_matrix,
    matrix_to_euler_sxyz,
    matrix_to_quaternion,
    matrix_to_rot6d,
    quaternion_to_matrix,
    rot6d_to_matrix,
)

finite = st.floats(-10, 10, allow_nan=False, width=64)
quaternions = arrays(np.float64, (4,), elements=finite).filter(lambda q: np.linalg.norm(q) > 1e-3)
angle = st.floats(-np.pi, np.pi, allow_nan=False)
euler_angles = st.tuples(angle, st.floats(-np.pi / 2, np.pi / 2), angle).map(np.array)


def rotation_from(quaternion: np.ndarray) -> np.ndarray:
    return quaternion_to_matrix(quaternion)


def assert_rotation(matrix: np.ndarray) -> None:
    np.testing.assert_allclose(matrix @ matrix.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(matrix), 1.0, atol=1e-12)


@settings(max_examples=200)
@given(quaternions)
def test_quaternion_matrix_round_trip(quaternion):
    matrix = quaternion_to_matrix(quaternion)
    assert_rotation(matrix)
    back = matrix_to_quaternion(matrix)
    unit = quaternion / np.linalg.norm(quaternion)
    assert back[0] >= 0
    # q and -q are the same rotation.
    assert min(np.abs(back - unit).max(), np.abs(back + unit).max()) < 1e-9
    np.testing.assert_allclose(quaternion_to_matrix(back), matrix, atol=1e-12)


@settings(max_examples=200)
@given(quaternions)
def test_rot6d_matrix_round_trip(quaternion):
    matrix = rotation_from(quaternion)
    rot6d = matrix_to_rot6d(matrix)
    np.testing.assert_array_equal(rot6d, np.concatenate([matrix[:, 0], matrix[:, 1]]))
    np.testing.assert_allclose(rot6d_to_matrix(rot6d), matrix, atol=1e-12)


@settings(max_examples=200)
@given(arrays(np.float64, (6,), elements=finite))
def test_any_non_degenerate_rot6d_gives_a_rotation(values):
    first, second = values[:3], values[3:]
    if np.linalg.norm(first) < 1e-3 or np.linalg.norm(np.cross(first, second)) < 1e-3 * np.linalg.norm(first):
        return
    matrix = rot6d_to_matrix(values)
    assert_rotation(matrix)
    # Gram-Schmidt keeps the first column's direction and the plane of the two.
    np.testing.assert_allclose(matrix[:, 0], first / np.linalg.norm(first), atol=1e-12)
    assert matrix[:, 1] @ second > 0


@settings(max_examples=200)
@given(euler_angles)
def test_euler_is_transforms3d_static_xyz(angles):
    np.testing.assert_allclose(euler_sxyz_to_matrix(angles), transforms3d.euler.euler2mat(*angles, "sxyz"), atol=1e-12)


@settings(max_examples=200)
@given(quaternions)
def test_matrix_euler_round_trip(quaternion):
    matrix = rotation_from(quaternion)
    angles = matrix_to_euler_sxyz(matrix)
    assert -np.pi / 2 <= angles[1] <= np.pi / 2
    # Near gimbal lock (pitch ±π/2) the split into roll and yaw is ill-conditioned: hypothesis found
    # quaternions with float32-epsilon components whose round trip is off by 1.9e-9.
    np.testing.assert_allclose(euler_sxyz_to_matrix(angles), matrix, atol=1e-8)


@settings(max_examples=200)
@given(euler_angles.filter(lambda a: abs(abs(a[1]) - np.pi / 2) > 1e-3))
def test_euler_matrix_round_trip_away_from_gimbal_lock(angles):
    np.testing.assert_allclose(matrix_to_euler_sxyz(euler_sxyz_to_matrix(angles)), angles, atol=1e-9)


@given(st.sampled_from([-1.0, 1.0]), angle, angle)
def test_gimbal_lock_still_reproduces_the_matrix(sign, rx, rz):
    matrix = euler_sxyz_to_matrix(np.array([rx, sign * np.pi / 2, rz]))
    np.testing.assert_allclose(euler_sxyz_to_matrix(matrix_to_euler_sxyz(matrix)), matrix, atol=1e-9)


def test_torch_in_torch_out_batched_and_differentiable():
    quaternion = torch.randn(7, 5, 4, dtype=torch.float64, requires_grad=True)
    matrix = quaternion_to_matrix(quaternion)
    assert isinstance(matrix, torch.Tensor) and matrix.shape == (7, 5, 3, 3)
    assert matrix_to_rot6d(matrix).shape == (7, 5, 6)
    assert matrix_to_euler_sxyz(matrix).shape == (7, 5, 3)
    assert matrix_to_quaternion(matrix).shape == (7, 5, 4)
    matrix_to_rot6d(matrix).sum().backward()
    assert torch.isfinite(quaternion.grad).all()
    assert torch.autograd.gradcheck(rot6d_to_matrix, (torch.randn(3, 6, dtype=torch.float64, requires_grad=True),))


def test_numpy_in_numpy_out_keeps_float32():
    matrix = euler_sxyz_to_matrix(np.zeros((2, 3), dtype=np.float32))
    assert isinstance(matrix, np.ndarray) and matrix.dtype == np.float32
    np.testing.assert_array_equal(matrix, np.broadcast_to(np.eye(3, dtype=np.float32), (2, 3, 3)))
