"""DexGraspNet's grasp energy on the project's differentiable ShadowHand.

E = w_fc E_fc + w_dis E_dis + w_pen E_pen + w_spen E_spen + w_joints E_joints, per hand:

- ``E_fc`` force closure: ``|Σ n_k|² + |Σ x_k × n_k|²`` for the chosen contact
  points x_k (object frame, metres) and the object's outward normals n_k there:
  zero when unit pushes along the normals balance in force and in torque
  about the object's origin (DexGraspNet's ``‖nᵀG‖²``);
- ``E_dis`` contact distance: ``Σ |d(x_k)|``, the contact points' distance to the
  object surface (metres);
- ``E_pen`` penetration: ``Σ`` over object surface points of their depth inside
  the hand (metres, the value of ``ugg.hand.distance.pen_sum``);
- ``E_spen`` self-penetration: ``ugg.hand.distance.self_penetration`` (metres);
- ``E_joints`` joint-limit violation: radians beyond the MJCF limits.

The contact points are ``n_contacts`` of the hand's contact candidates (points
on the palmar side of the phalanges), chosen per hand by index.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from ugg.conventions import POSE_JOINTS
from ugg.hand.distance import (
    hand_signed_distance,
    joint_limit_violation,
    self_penetration,
)
from ugg.hand.geometry import HandPoints, points_in_world
from ugg.hand.kinematics import forward_kinematics
from ugg.seed.object_surface import ObjectSurface
from ugg.seed.params import EnergyWeights


class EnergyTerms(NamedTuple):
    """The unweighted terms, each (B,)."""

    fc: torch.Tensor
    dis: torch.Tensor
    pen: torch.Tensor
    spen: torch.Tensor
    joints: torch.Tensor

    def total(self, weights: EnergyWeights) -> torch.Tensor:
        """The weighted sum (B,)."""
        return (
            weights.fc * self.fc
            + weights.dis * self.dis
            + weights.pen * self.pen
            + weights.spen * self.spen
            + weights.joints * self.joints
        )


def penetration_depth_sum(pose: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """``ugg.hand.distance.pen_sum`` (B,) for object points (N, 3), with its gradient, cheaper.

    Only points inside a hand contribute to the sum or to its gradient, and
    they are few: the depths are found once without autograd, and only each
    hand's inside points (padded to the batch's largest count with points that
    are outside and so add 0) are evaluated again with it. For 32 hands and
    2048 points that is 36 ms of CPU per forward and backward against 47.
    """
    with torch.no_grad():
        inside = hand_signed_distance(pose, points) > 0
    count = max(int(inside.sum(dim=1).max()), 1)
    # Stable sort puts each hand's inside points first, in their original order.
    first = torch.argsort((~inside).to(torch.uint8), dim=1, stable=True)[:, :count]
    return torch.relu(hand_signed_distance(pose, points[first])).sum(dim=-1)


def self_penetration_sparse(pose: torch.Tensor) -> torch.Tensor:
    """``ugg.hand.distance.self_penetration`` (B,), with autograd only through the hands
    that penetrate themselves (the others have value and gradient 0): half the
    cost when, as usual, few do."""
    with torch.no_grad():
        active = (self_penetration(pose) > 0).nonzero().squeeze(1)
    energy = torch.zeros(pose.shape[0], dtype=pose.dtype, device=pose.device)
    if len(active) == 0:
        return energy
    return energy.index_put((active,), self_penetration(pose[active]))


def force_closure_residual(points: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
    """``|Σ n|² + |Σ x × n|²`` (B,) for contact points and unit normals (B, K, 3)."""
    force = normals.sum(dim=1)
    torque = torch.linalg.cross(points, normals, dim=-1).sum(dim=1)
    return force.square().sum(-1) + torque.square().sum(-1)


class SeedEnergy:
    """The energy of hands (B, 31) with chosen contact candidates (B, K) on one object.

    ``penetration_points`` (N, 3) are the object points whose depth in the hand
    is penalised (the catalogue's surface samples); ``candidates`` are the
    hand's contact candidates in link frames.
    """

    def __init__(self, surface: ObjectSurface, penetration_points: torch.Tensor, candidates: HandPoints):
        self.surface = surface
        self.penetration_points = penetration_points
        self.candidates = candidates

    @property
    def n_candidates(self) -> int:
        return len(self.candidates.link)

    def contact_points(self, pose: torch.Tensor, contact_index: torch.Tensor) -> torch.Tensor:
        """World positions (B, K, 3) of the chosen candidates (B, K)."""
        every, _ = points_in_world(forward_kinematics(pose), self.candidates)
        return torch.gather(every, 1, contact_index.unsqueeze(-1).expand(-1, -1, 3))

    def terms(self, pose: torch.Tensor, contact_index: torch.Tensor) -> EnergyTerms:
        contacts = self.contact_points(pose, contact_index)
        query = self.surface.query(contacts)
        return EnergyTerms(
            fc=force_closure_residual(contacts, query.normal),
            dis=query.distance.abs().sum(-1),
            pen=penetration_depth_sum(pose, self.penetration_points),
            spen=self_penetration_sparse(pose),
            joints=joint_limit_violation(pose[:, POSE_JOINTS]),
        )
