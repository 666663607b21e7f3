"""The one mapping between the pose/anchor/point conventions (metres, radians) and the
model's normalised inputs (paper appendix A: everything roughly in [-1, 1]).

- joints: linearly from the hand's MJCF limits ``Hand.joint_lower .. joint_upper`` to [-1, 1];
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
def _limits(hand, device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    return (
        torch.tensor(hand.joint_lower, dtype=dtype, device=device),
        torch.tensor(hand.joint_upper, dtype=dtype, device=device),
    )


def normalize_joints(hand, joints: torch.Tensor) -> torch.Tensor:
    """Joint angles (..., n_joints) rad of ``hand`` (a ``ugg.hand.registry.Hand``) -> [-1, 1] by its MJCF
    limits (values beyond the limits go beyond ±1)."""
    lower, upper = _limits(hand, joints.device, joints.dtype)
    return 2 * (joints - lower) / (upper - lower) - 1


def denormalize_joints(hand, normalized: torch.Tensor, clamp: bool = True) -> torch.Tensor:
    """Inverse of ``normalize_joints``; with ``clamp`` the angles are clamped to the limits."""
    lower, upper = _limits(hand, normalized.device, normalized.dtype)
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


def normalize_pose(hand, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A pose vector (..., hand.pose_dim) as normalised (joints (..., n_joints), rot6d (..., 6), translation (..., 3))."""
    return (
        normalize_joints(hand, pose[..., POSE_JOINTS]),
        pose[..., POSE_ROT6D],
        normalize_translation(pose[..., POSE_TRANSLATION]),
    )


def pose_from_normalized(hand, joints: torch.Tensor, rot6d: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """The pose vector (..., hand.pose_dim) from normalised parts: joints clamped to the limits,
    rot6d replaced by the two columns of the rotation it stands for (Gram-Schmidt)."""
    from ugg.hand.rotations import matrix_to_rot6d, rot6d_to_matrix

    return torch.cat(
        [
            denormalize_translation(translation),
            matrix_to_rot6d(rot6d_to_matrix(rot6d)),
            denormalize_joints(hand, joints, clamp=True),
        ],
        dim=-1,
    )
