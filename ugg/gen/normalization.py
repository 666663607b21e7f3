"""The one mapping between the pose/anchor/point conventions (metres, radians) and the
model's normalised inputs (paper appendix A: everything roughly in [-1, 1]).

- joints: linearly from the MJCF limits ``Hand.joint_lower .. joint_upper`` (the ShadowHand's) to [-1, 1];
- translation: from [-0.3, 0.3] m (``conventions.TRANSLATION_RANGE_M``) to [-1, 1];
- rot6d: unchanged (its entries already lie in [-1, 1]);
- object points and contact anchors: divided by ``OBJECT_RANGE_M`` = 0.15 m, the
  largest catalogue scale, so every scaled object lies inside the unit ball
  (the paper leaves this to LION's own normalisation; it is chosen here so that
  anchors and points share one frame with the object latent's local points).

Every function is differentiable torch and follows the input's dtype and device.
"""

from __future__ import annotations

import functools

import torch

from ugg.conventions import POSE_JOINTS, POSE_ROT6D, POSE_TRANSLATION, SCALES, TRANSLATION_RANGE_M

#: Object points and anchors are divided by this (metres): the largest scale.
OBJECT_RANGE_M: float = max(SCALES)


@functools.cache
def _limits(device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    from ugg.hand.registry import DEFAULT_HAND, get_hand

    JOINT_LOWER, JOINT_UPPER = get_hand(DEFAULT_HAND).joint_lower, get_hand(DEFAULT_HAND).joint_upper

    return (
        torch.tensor(JOINT_LOWER, dtype=dtype, device=device),
        torch.tensor(JOINT_UPPER, dtype=dtype, device=device),
    )


def normalize_joints(joints: torch.Tensor) -> torch.Tensor:
    """Joint angles (..., 22) rad -> [-1, 1] by the MJCF limits (values beyond the limits go beyond ±1)."""
    lower, upper = _limits(joints.device, joints.dtype)
    return 2 * (joints - lower) / (upper - lower) - 1


def denormalize_joints(normalized: torch.Tensor, clamp: bool = True) -> torch.Tensor:
    """Inverse of ``normalize_joints``; with ``clamp`` the angles are clamped to the limits."""
    lower, upper = _limits(normalized.device, normalized.dtype)
    joints = lower + (normalized + 1) * (upper - lower) / 2
    return torch.clamp(joints, lower, upper) if clamp else joints


def normalize_translation(translation: torch.Tensor) -> torch.Tensor:
    """Palm translation (..., 3) m -> [-1, 1] over [-0.3, 0.3] m."""
    return translation / TRANSLATION_RANGE_M


def denormalize_translation(normalized: torch.Tensor) -> torch.Tensor:
    return normalized * TRANSLATION_RANGE_M


def normalize_points(points: torch.Tensor) -> torch.Tensor:
    """Object-frame points or anchors (..., 3) m -> the model's unit ball."""
    return points / OBJECT_RANGE_M


def denormalize_points(normalized: torch.Tensor) -> torch.Tensor:
    return normalized * OBJECT_RANGE_M


def normalize_pose(pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A pose vector (..., 31) as normalised (joints (..., 22), rot6d (..., 6), translation (..., 3))."""
    return (
        normalize_joints(pose[..., POSE_JOINTS]),
        pose[..., POSE_ROT6D],
        normalize_translation(pose[..., POSE_TRANSLATION]),
    )


def pose_from_normalized(joints: torch.Tensor, rot6d: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """The pose vector (..., 31) from normalised parts: joints clamped to the limits,
    rot6d replaced by the two columns of the rotation it stands for (Gram-Schmidt)."""
    from ugg.hand.rotations import matrix_to_rot6d, rot6d_to_matrix

    return torch.cat(
        [
            denormalize_translation(translation),
            matrix_to_rot6d(rot6d_to_matrix(rot6d)),
            denormalize_joints(joints, clamp=True),
        ],
        dim=-1,
    )
