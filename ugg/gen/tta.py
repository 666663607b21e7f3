"""Test-time adaptation (paper §4 and appendix B.3, after GraspTTA).

Generated hands are refined by Adam (200 steps by default, the paper 100: see ``TTAParams``) on

    L = ω_pen L_pen + ω_spen L_spen + ω_joint L_joint + ω_cont L_cont,  ω = (10, 0.01, 0.01, 10),

with the hand model's own terms (``ugg.hand.distance``: L_pen is DexGraspNet's
summed depth of object points inside the hand, ``pen_sum``; L_spen the hand's
self-penetration, ``self_penetration``; L_joint the radians beyond the MJCF
limits) and the paper's contact loss L_cont = Σ_i d(c_i, S_h), each generated
anchor's unsigned distance to the hand surface (``anchor_distance``).

They are evaluated as the seed energy evaluates them (``TTALoss``): the forward
kinematics once per step (``hand_placement``), shared by every term, and the two
penetration sums by the seed's culled ``ObjectPenetration`` (built once per
object) and ``HandSelfPenetration``, which measure only the points whose
covering sphere reaches a primitive. The values and gradients are those of the
exact functions up to the order of floating-point additions (``exact_tta_terms``
keeps the exact form, as the tests' and benchmarks' reference).

The descent is ``ugg.seed.optimizer.descend`` (Adam, cosine-decayed step), the
anchors riding along as its fixed second argument. At the end rot6d is made
orthonormal and the joints are clamped to their limits.
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass
from typing import NamedTuple

import numpy as np
import torch

from ugg.conventions import POSE_JOINTS, POSE_ROT6D, POSE_TRANSLATION
from ugg.errors import BadInput
from ugg.gen.normalization import normalize_pose, pose_from_normalized
from ugg.hand.distance import (
    anchor_distance,
    hand_placement,
    joint_limit_violation,
    pen_sum,
    placed_anchor_distance,
    self_penetration,
)
from ugg.hand.geometry import primitives, surface_points
from ugg.seed.optimizer import descend
from ugg.seed.proximity import HandSelfPenetration, ObjectPenetration


#: The losses ``adapt`` can descend (``TTAParams.objective``).
TTA_OBJECTIVES = ("anchors", "dexgraspnet")
#: How the ``dexgraspnet`` objective picks its contact candidates (``TTAParams.contacts``).
TTA_CONTACTS = ("anchors", "random")


@dataclass(frozen=True)
class TTAParams:
    """Steps, Adam's initial step size and the loss weights (Table 3's ω).

    The paper adapts for 100 steps. Here 200 steps from a step size of 0.005 are the default: on the
    shipped generator's held-out samples they took SAPIEN success from 22.9 % (100 steps at 0.002) to
    35.4 %, with larger steps pushing hands off their grasps (``benchmarks/bench_tta.py``, README).
    """

    steps: int = 200
    learning_rate: float = 0.005
    pen: float = 10.0
    spen: float = 0.01
    joint: float = 0.01
    cont: float = 10.0
    #: The joints' step size as a multiple of ``learning_rate`` (Adam's step is about its step size in
    #: each coordinate, so one size is 5 mm of translation and 0.29 degrees of a finger joint alike);
    #: 1 is the paper's single step size.
    joint_step: float = 1.0
    #: What the descent lowers (``TTA_OBJECTIVES``): ``anchors``, the paper's loss above; ``dexgraspnet``,
    #: the seed's energy (``ugg.seed.energy``, its weights) with the hand's contact candidates nearest the
    #: anchors as its contacts, so the generated anchors choose which parts of the hand touch and the
    #: force-closure, distance and penetration terms make the touch hold (the weights above go unused).
    objective: str = "anchors"
    #: Before the descent each hand is pulled back this far (metres) along its approach direction (the
    #: seed's: between the palm normal and the fingers, ``ugg.seed.initialization``), and its joints moved
    #: this fraction of the way to the seed's open hand: a hand generated inside the object then closes
    #: on it from outside, as the seed's hands do, instead of being pushed out by the penetration term.
    retreat_m: float = 0.0
    open_hand: float = 0.0
    #: The ``dexgraspnet`` objective's contacts (``TTA_CONTACTS``): ``anchors``, the candidate nearest each
    #: generated anchor; ``random``, the seed's draw (``SeedParams().n_contacts`` candidates per hand,
    #: from the sampling's own seeded stream). With ``restarts`` > 1, each hand descends from the same
    #: start with that many random draws and keeps the lowest-energy result, as the seed's restarts do.
    contacts: str = "anchors"
    restarts: int = 1

    def __post_init__(self) -> None:
        if self.objective not in TTA_OBJECTIVES:
            raise BadInput(f"the TTA objective must be one of {', '.join(TTA_OBJECTIVES)}, got {self.objective!r}")
        if self.contacts not in TTA_CONTACTS or self.restarts < 1:
            raise BadInput(f"TTA contacts must be one of {', '.join(TTA_CONTACTS)} and restarts >= 1, "
                             f"got {self.contacts!r}, {self.restarts}")
        if self.objective == "anchors" and (self.contacts != "anchors" or self.restarts != 1):
            raise BadInput("TTA contacts and restarts choose the dexgraspnet objective's contacts: "
                             "the anchors objective pulls to every anchor once")
        if self.objective == "dexgraspnet" and self.joint_step != 1:
            raise BadInput("the dexgraspnet objective descends as the seed does, with one step size (joint_step 1)")
        if self.retreat_m < 0 or not 0 <= self.open_hand <= 1:
            raise BadInput(f"retreat_m must be >= 0 and open_hand in [0, 1], got {self.retreat_m}, {self.open_hand}")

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


@functools.lru_cache(maxsize=8)
def _hand_self_penetration(hand, device: torch.device, dtype: torch.dtype) -> HandSelfPenetration:
    """The culled ``self_penetration`` of ``hand`` on its default 512 surface points (read-only, cached)."""
    return HandSelfPenetration(hand, surface_points(hand, 512), primitives(hand, device, dtype))


class TTALoss:
    """The adaptation terms of ``hand``'s grasps (a ``ugg.hand.registry.Hand``) on one object's points
    (N, 3), metres.

    Building it groups the object points into the seed's culling clusters
    (``ObjectPenetration``), once per object; each ``terms`` call then runs the
    forward kinematics once and evaluates every term on that placement.
    """

    def __init__(self, hand, object_points: torch.Tensor):
        self.hand = hand
        self.prims = primitives(hand, object_points.device, object_points.dtype)
        self.object_penetration = ObjectPenetration(object_points)
        self.hand_self_penetration = _hand_self_penetration(hand, object_points.device, object_points.dtype)

    def terms(self, pose: torch.Tensor, anchors: torch.Tensor, skip: frozenset[str] = frozenset()) -> TTATerms:
        """The terms for hands (B, pose_dim) and their anchors (B, N_c, 3): those of ``exact_tta_terms``;
        the terms named in ``skip`` are zeros, not computed (for a loss that weights them 0)."""
        placement = hand_placement(self.hand, pose, self.prims)
        zeros = pose.new_zeros(pose.shape[0])
        return TTATerms(
            pen=zeros if "pen" in skip else self.object_penetration.depth_sum(
                placement.translation, placement.rotation, placement.frames, self.prims),
            spen=zeros if "spen" in skip else self.hand_self_penetration.depth_sum(placement.links, placement.frames, self.prims),
            joint=zeros if "joint" in skip else joint_limit_violation(self.hand, placement.joints),
            cont=zeros if "cont" in skip else placed_anchor_distance(placement, anchors, self.prims).sum(dim=-1),
        )


def tta_terms(hand, pose: torch.Tensor, object_points: torch.Tensor, anchors: torch.Tensor) -> TTATerms:
    """The terms for hands (B, pose_dim) of ``hand``, object points (N, 3) and their anchors (B, N_c, 3),
    metres (one-off: ``adapt`` builds its ``TTALoss`` once for all its steps)."""
    return TTALoss(hand, object_points).terms(pose, anchors)


def exact_tta_terms(hand, pose: torch.Tensor, object_points: torch.Tensor, anchors: torch.Tensor) -> TTATerms:
    """``tta_terms`` from the uncut functions of ``ugg.hand.distance``: every object and hand
    point against every primitive, the forward kinematics once per term (the reference)."""
    return TTATerms(
        pen=pen_sum(hand, pose, object_points),
        spen=self_penetration(hand, pose),
        joint=joint_limit_violation(hand, pose[:, POSE_JOINTS]),
        cont=anchor_distance(hand, pose, anchors).sum(dim=-1),
    )


def closest_on_mesh(anchors: torch.Tensor, vertices: np.ndarray, faces: np.ndarray) -> torch.Tensor:
    """The closest points (..., 3) of the mesh (vertices (V, 3), faces (F, 3)) to ``anchors`` (..., 3),
    in the anchors' dtype: trimesh's exact point-to-triangle query, in float64."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    closest, _, _ = trimesh.proximity.closest_point(mesh, anchors.detach().reshape(-1, 3).double().numpy())
    return torch.as_tensor(closest, dtype=anchors.dtype).reshape(anchors.shape)


def dexgraspnet_contacts(energy, pose: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """For each hand (B, pose_dim) and each of its anchors (B, N_c, 3): the index (B, N_c) of the hand's
    contact candidate (``energy.candidates``, placed by the pose) nearest that anchor."""
    with torch.no_grad():
        every = torch.arange(energy.n_candidates).expand(pose.shape[0], -1)
        placed = energy.contact_points(energy.placement(pose), every)
        return torch.cdist(anchors.to(placed.dtype), placed).argmin(dim=-1)


def pulled_back(hand, pose: torch.Tensor, retreat_m: float, open_hand: float) -> torch.Tensor:
    """Hands (B, pose_dim) of ``hand`` moved ``retreat_m`` back along their approach direction, joints ``open_hand`` of
    the way to the seed's open hand (see ``TTAParams``)."""
    from ugg.hand.rotations import rot6d_to_matrix
    from ugg.seed.initialization import open_hand_joints

    pose = pose.detach().clone()
    palm = rot6d_to_matrix(pose[:, POSE_ROT6D])
    approach = (palm @ torch.tensor(hand.spec.palm_in_approach_frame().T, dtype=pose.dtype))[:, :, 2]
    pose[:, POSE_TRANSLATION] -= retreat_m * approach
    open_joints = torch.tensor(open_hand_joints(hand), dtype=pose.dtype)
    pose[:, POSE_JOINTS] = (1 - open_hand) * pose[:, POSE_JOINTS] + open_hand * open_joints
    return pose


def adapt(hand, pose: torch.Tensor, object_points: torch.Tensor, anchors: torch.Tensor, params: TTAParams,
          normals: torch.Tensor | None = None, generator: torch.Generator | None = None) -> torch.Tensor:
    """Adapted poses (B, pose_dim) of ``hand``: ``params.steps`` Adam steps on the loss, then rot6d orthonormalised
    and joints clamped. CPU ops only; deterministic given ``generator``, the seeded stream that the
    ``random`` contacts are drawn from (no other randomness). ``normals`` (N, 3), the outward
    normals at ``object_points``, are needed by the ``dexgraspnet`` objective."""
    if params.steps == 0:
        adapted = pose.detach()
    elif params.objective == "dexgraspnet":
        adapted = _seed_descent(hand, pose, object_points, anchors, params, normals, generator)
    else:
        loss = TTALoss(hand, object_points)
        # A term weighted 0 adds exactly nothing (0 · x = 0, and 0 to its gradient), so it is not computed.
        unweighted = frozenset(name for name in TTATerms._fields if getattr(params, name) == 0)

        def energy(p, a):
            return loss.terms(p, a, unweighted).total(params)

        start = pulled_back(hand, pose, params.retreat_m, params.open_hand) if params.retreat_m or params.open_hand else pose
        if params.joint_step == 1:
            adapted, _ = descend(energy, start, anchors, params.steps, params.learning_rate)
        else:
            # Adam's step is scale-free per coordinate, so descending in joints / joint_step moves the
            # joints joint_step times as far per step as the rest.
            scale = torch.ones(pose.shape[-1], dtype=pose.dtype)
            scale[POSE_JOINTS] = params.joint_step
            adapted, _ = descend(lambda u, a: energy(u * scale, a), start / scale, anchors, params.steps,
                                 params.learning_rate)
            adapted = adapted * scale
    joints, rot6d, translation = normalize_pose(hand, adapted)
    return pose_from_normalized(hand, joints, rot6d, translation)


def _seed_descent(hand, pose: torch.Tensor, object_points: torch.Tensor, anchors: torch.Tensor, params: TTAParams,
                  normals: torch.Tensor | None, generator: torch.Generator | None) -> torch.Tensor:
    """The seed's optimiser (``adam_with_restarts`` on ``SeedEnergy`` with the seed's weights) started
    from the generated hands, pulled back and opened as ``params`` says."""
    from ugg.hand.geometry import contact_candidates
    from ugg.seed.energy import SeedEnergy
    from ugg.seed.object_surface import ObjectSurface
    from ugg.seed.optimizer import adam_with_restarts
    from ugg.seed.params import AdamRestarts, EnergyWeights, SeedParams

    if normals is None:
        raise BadInput("the dexgraspnet TTA objective needs the object's normals")
    seed_energy = SeedEnergy(hand, ObjectSurface(object_points, normals), object_points, contact_candidates(hand))
    start = pulled_back(hand, pose, params.retreat_m, params.open_hand) if params.retreat_m or params.open_hand else pose
    if params.contacts == "anchors":
        # Chosen where the generator put the hand, before any pull-back.
        chosen = dexgraspnet_contacts(seed_energy, pose, anchors)

        def starts():
            return start, chosen
    else:
        if generator is None:
            raise BadInput("random TTA contacts are drawn from the sampling's seeded stream: pass a generator")
        shape = (pose.shape[0], SeedParams().n_contacts)

        def starts():
            return start, torch.randint(seed_energy.n_candidates, shape, generator=generator)
    weights = EnergyWeights()
    return adam_with_restarts(
        lambda p, index: seed_energy.terms(p, index).total(weights), starts, params.steps * params.restarts,
        AdamRestarts(restarts=params.restarts, learning_rate=params.learning_rate),
    )
