"""Test-time adaptation (paper §4 and appendix B.3, after GraspTTA).

Generated hands are refined by Adam, 100 steps by default, on

    L = ω_pen L_pen + ω_spen L_spen + ω_joint L_joint + ω_cont L_cont,  ω = (10, 0.01, 0.01, 10),

with the hand model's own terms, the ones the seed energy computes faster
(``ugg.hand.distance``: L_pen is DexGraspNet's summed depth of object points
inside the hand, ``pen_sum``; L_spen the hand's self-penetration; L_joint the
radians beyond the MJCF limits) and the paper's contact loss L_cont = Σ_i d(c_i, S_h), each generated
anchor's unsigned distance to the hand surface (``ugg.hand.anchor_distance``).
The descent is ``ugg.seed.optimizer.descend`` (Adam, cosine-decayed step), the
anchors riding along as its fixed second argument. At the end rot6d is made
orthonormal and the joints are clamped to their limits.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import NamedTuple

import torch

from ugg.conventions import POSE_JOINTS
from ugg.gen.normalization import normalize_pose, pose_from_normalized
from ugg.hand.distance import anchor_distance, joint_limit_violation, pen_sum, self_penetration
from ugg.seed.optimizer import descend


@dataclass(frozen=True)
class TTAParams:
    """Steps, Adam's initial step size and the loss weights (Table 3's ω)."""

    steps: int = 100
    learning_rate: float = 0.002
    pen: float = 10.0
    spen: float = 0.01
    joint: float = 0.01
    cont: float = 10.0

    def to_dict(self) -> dict:
        return asdict(self)


class TTATerms(NamedTuple):
    """The unweighted terms (B,) of the adaptation loss."""

    pen: torch.Tensor
    spen: torch.Tensor
    joint: torch.Tensor
    cont: torch.Tensor

    def total(self, params: TTAParams) -> torch.Tensor:
        return params.pen * self.pen + params.spen * self.spen + params.joint * self.joint + params.cont * self.cont


def tta_terms(pose: torch.Tensor, object_points: torch.Tensor, anchors: torch.Tensor) -> TTATerms:
    """The terms for hands (B, 31), object points (N, 3) and their anchors (B, N_c, 3), metres."""
    return TTATerms(
        pen=pen_sum(pose, object_points),
        spen=self_penetration(pose),
        joint=joint_limit_violation(pose[:, POSE_JOINTS]),
        cont=anchor_distance(pose, anchors).sum(dim=-1),
    )


def adapt(pose: torch.Tensor, object_points: torch.Tensor, anchors: torch.Tensor, params: TTAParams) -> torch.Tensor:
    """Adapted poses (B, 31): ``params.steps`` Adam steps on the loss, then rot6d orthonormalised
    and joints clamped. Deterministic: no randomness, CPU ops only."""
    if params.steps == 0:
        adapted = pose.detach()
    else:
        adapted, _ = descend(
            lambda p, a: tta_terms(p, object_points, a).total(params), pose, anchors, params.steps, params.learning_rate
        )
    joints, rot6d, translation = normalize_pose(adapted)
    return pose_from_normalized(joints, rot6d, translation)
