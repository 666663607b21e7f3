"""DexGraspNet's grasp energy on the project's differentiable hand (any registered hand).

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

import numpy as np
import torch

from ugg.hand.distance import HandPlacement, hand_placement, joint_limit_violation
from ugg.hand.geometry import HandPoints, primitives, surface_points
from ugg.hand.registry import Hand
from ugg.seed.object_surface import ObjectSurface
from ugg.seed.params import EnergyWeights
from ugg.seed.proximity import HandSelfPenetration, ObjectPenetration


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


def force_closure_residual(points: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
    """``|Σ n|² + |Σ x × n|²`` (B,) for contact points and unit normals (B, K, 3)."""
    force = normals.sum(dim=1)
    torque = torch.linalg.cross(points, normals, dim=-1).sum(dim=1)
    return force.square().sum(-1) + torque.square().sum(-1)


class SeedEnergy:
    """The energy of hands (B, hand.pose_dim) with chosen contact candidates (B, K) on one object.

    ``penetration_points`` (N, 3) are the object points whose depth in the hand
    is penalised (the catalogue's surface samples); ``candidates`` are the
    hand's contact candidates in link frames; ``self_points`` the hand surface
    points of the self-penetration (``surface_points(512)``, as
    ``self_penetration``'s default).

    One evaluation runs the forward kinematics once and shares the palm-frame
    link and primitive frames between the terms; the penetration terms measure
    only the points that can be inside a primitive (``ugg.seed.proximity``).
    """

    def __init__(
        self,
        hand: Hand,
        surface: ObjectSurface,
        penetration_points: torch.Tensor,
        candidates: HandPoints,
        self_points: HandPoints | None = None,
    ):
        self.hand = hand
        self.surface = surface
        self.penetration_points = penetration_points
        self.candidates = candidates
        like = penetration_points
        self.prims = primitives(hand, like.device, like.dtype)
        self.object_penetration = ObjectPenetration(penetration_points)
        self.hand_self_penetration = HandSelfPenetration(
            hand, surface_points(hand, 512) if self_points is None else self_points, self.prims
        )
        self._candidate_link = torch.tensor(np.asarray(candidates.link), device=like.device)
        self._candidate_points = torch.tensor(np.asarray(candidates.points), dtype=like.dtype, device=like.device)

    @property
    def n_candidates(self) -> int:
        return len(self.candidates.link)

    def placement(self, pose: torch.Tensor) -> HandPlacement:
        """The palm, link and primitive frames of hands (B, D), differentiable in the pose."""
        return hand_placement(self.hand, pose, self.prims)

    def contact_points(self, placement: HandPlacement, contact_index: torch.Tensor) -> torch.Tensor:
        """Object-frame positions (B, K, 3) of the chosen candidates (B, K)."""
        hand = torch.arange(contact_index.shape[0], device=contact_index.device)[:, None]
        link = self._candidate_link[contact_index]
        rotation, translation = placement.links.rotation[hand, link], placement.links.translation[hand, link]
        in_palm = (rotation @ self._candidate_points[contact_index][..., None]).squeeze(-1) + translation
        return in_palm @ placement.rotation.transpose(-1, -2) + placement.translation[:, None, :]

    def terms(self, pose: torch.Tensor, contact_index: torch.Tensor) -> EnergyTerms:
        placement = self.placement(pose)
        contacts = self.contact_points(placement, contact_index)
        query = self.surface.query(contacts)
        return EnergyTerms(
            fc=force_closure_residual(contacts, query.normal),
            dis=query.distance.abs().sum(-1),
            pen=self.object_penetration.depth_sum(
                placement.translation, placement.rotation, placement.frames, self.prims
            ),
            spen=self.hand_self_penetration.depth_sum(placement.links, placement.frames, self.prims),
            joints=joint_limit_violation(self.hand, placement.joints),
        )
