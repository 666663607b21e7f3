"""Batched, differentiable forward kinematics of a hand in torch.

Hand pose (B, hand.pose_dim) = translation (3, metres) | rot6d (6) | the hand's
joint angles (rad, ``hand.joint_names`` order), the layout of ``ugg.conventions``.
Translation and rotation place the root (palm) body frame in the world; the
output gives every link's body frame, in ``hand.link_names`` order (root first).
Every function takes the hand (``ugg.hand.registry.Hand``) first.

Dtype and device follow the pose tensor (float32 or float64; CPU or CUDA). The
kinematic tree is parsed from the MJCF (body offsets, joint axes) in float64 and
cast once per (device, dtype).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from ugg.conventions import POSE_JOINTS, POSE_ROT6D, POSE_TRANSLATION
from ugg.errors import BadInput
from ugg.hand.registry import Hand
from ugg.hand.rotations import quaternion_to_matrix, rot6d_to_matrix


class LinkFrames(NamedTuple):
    """Link body frames: ``rotation`` (B, L, 3, 3) and ``translation`` (B, L, 3).

    A point p given in link l's frame is at ``rotation[:, l] @ p + translation[:, l]``.
    """

    rotation: torch.Tensor
    translation: torch.Tensor


@dataclass(frozen=True)
class KinematicTree:
    """The hand's kinematic constants on one device and dtype.

    ``offset_rotation``/``offset_translation`` (L, 3, 3)/(L, 3): each body frame in
    its parent's frame at zero joint angle (identity for the palm). Joint k
    rotates link k + 1 about ``axis[k]`` (its own frame); ``skew``/``skew_squared``
    are the cross-product matrix of that axis and its square, for Rodrigues'
    formula. ``moves[l, k]`` says whether joint k moves link l.
    """

    parents: tuple[int, ...]
    offset_rotation: torch.Tensor
    offset_translation: torch.Tensor
    axis: torch.Tensor
    skew: torch.Tensor
    skew_squared: torch.Tensor
    moves: torch.Tensor


@functools.lru_cache(maxsize=8)
def _tree_float64(hand: Hand) -> KinematicTree:
    links = hand.description.links
    offset_rotation = quaternion_to_matrix(np.stack([link.quat for link in links]))
    offset_translation = np.stack([link.pos for link in links])
    axis = np.stack([link.joint.axis for link in links[1:]])
    skew = np.zeros((len(axis), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    skew -= skew.transpose(0, 2, 1)
    moves = np.zeros((len(links), len(axis)), dtype=bool)
    for index in range(1, len(links)):
        parent = links[index].parent
        moves[index] = moves[parent]
        moves[index, index - 1] = True
    return KinematicTree(
        parents=tuple(link.parent for link in links),
        offset_rotation=torch.from_numpy(offset_rotation),
        offset_translation=torch.from_numpy(offset_translation),
        axis=torch.from_numpy(axis),
        skew=torch.from_numpy(skew),
        skew_squared=torch.from_numpy(skew @ skew),
        moves=torch.from_numpy(moves),
    )


@functools.lru_cache(maxsize=16)
def kinematic_tree(hand: Hand, device: torch.device, dtype: torch.dtype) -> KinematicTree:
    """The hand's kinematic constants cast to ``device``/``dtype`` (cached)."""
    tree = _tree_float64(hand)
    return KinematicTree(
        parents=tree.parents,
        **{
            name: getattr(tree, name).to(device=device, dtype=dtype)
            for name in ("offset_rotation", "offset_translation", "axis", "skew", "skew_squared")
        },
        moves=tree.moves.to(device=device),
    )


def split_pose(hand: Hand, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(translation (B, 3), palm rotation matrix (B, 3, 3), joints (B, J)) of poses (B, hand.pose_dim)."""
    if pose.shape[-1] != hand.pose_dim:
        raise BadInput(f"a {hand.id} hand pose has {hand.pose_dim} numbers, got shape {tuple(pose.shape)}")
    return pose[..., POSE_TRANSLATION], rot6d_to_matrix(pose[..., POSE_ROT6D]), pose[..., POSE_JOINTS]


def link_frames_in_palm(hand: Hand, joints: torch.Tensor) -> LinkFrames:
    """Every link's frame in the palm frame for joint angles (B, hand.n_joints)."""
    if joints.shape[-1] != hand.n_joints:
        raise BadInput(f"the {hand.id} hand has {hand.n_joints} joints, got shape {tuple(joints.shape)}")
    tree = kinematic_tree(hand, joints.device, joints.dtype)
    angle = joints[..., None, None]
    eye = torch.eye(3, dtype=joints.dtype, device=joints.device)
    joint_rotation = eye + torch.sin(angle) * tree.skew + (1 - torch.cos(angle)) * tree.skew_squared
    # Child frame relative to parent: the body offset, then the joint's rotation.
    relative = tree.offset_rotation[1:] @ joint_rotation
    batch = joints.shape[:-1]
    rotations = [eye.expand(*batch, 3, 3)]
    translations = [torch.zeros(*batch, 3, dtype=joints.dtype, device=joints.device)]
    for link in range(1, len(tree.parents)):
        parent = tree.parents[link]
        rotations.append(rotations[parent] @ relative[..., link - 1, :, :])
        translations.append(translations[parent] + rotations[parent] @ tree.offset_translation[link])
    return LinkFrames(torch.stack(rotations, dim=-3), torch.stack(translations, dim=-2))


def forward_kinematics(hand: Hand, pose: torch.Tensor) -> LinkFrames:
    """World frames of all links (B, L, ...) for hand poses (B, hand.pose_dim)."""
    translation, rotation, joints = split_pose(hand, pose)
    local = link_frames_in_palm(hand, joints)
    return LinkFrames(
        rotation[..., None, :, :] @ local.rotation,
        (rotation[..., None, :, :] @ local.translation[..., None]).squeeze(-1) + translation[..., None, :],
    )


def to_palm_frame(hand: Hand, pose: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """World points (B, N, 3) or (N, 3) expressed in each hand's palm frame: (B, N, 3)."""
    translation, rotation, _ = split_pose(hand, pose)
    return (points - translation[..., None, :]) @ rotation
