"""Squeeze (DESIGN §4): the joint angles a gravity trial starts from and drives towards.

A grasp from an optimiser or a generator rests its fingers on the object
surface; position-driven at exactly those angles, the fingers press with no
force and the object slides out. The squeeze moves each finger link that
touches the object so that its contact point would lie ``depth`` further inside,
which the joint drives then turn into grip force.

For every finger link (all links but the palm), the contact point is the link's
surface sample deepest into the object, or nearest to it: the object is a
surface point cloud with outward normals, and a hand point p whose nearest
object point is o with normal n lies at signed distance (p - o) . n
(negative inside). A link touches when that distance is below
``contact_threshold``. The wanted displacement of its contact point is
``-depth * n``; one step on the hand's joints approaches all of them at once:

- ``"dls"``: damped least squares, dq = (J^T J + damping I)^-1 J^T e, with J the
  (3 x J) contact-point Jacobians of the touching links stacked, e their
  displacements. Probe finding: 5 mm depth by this step gave 83 % of the
  DexGraspNet sample holding in all six directions, against 59 % unsqueezed.
- ``"gradient"``: DexGraspNet's validator, dq = gradient_gain * J^T e (its
  ``grad_move`` 500 times the gradient 2 J^T e of the squared error); DexGraspNet
  used depth 1 mm and contact threshold 1 mm.

Each joint change is then clipped to +-``max_joint_step`` and the result clamped
to the joint limits. Joints that move no touching link keep their angles
exactly (up to that clamp: DexGraspNet's own grasps exceed the MJCF limits by
up to 0.58 rad), so fingers away from the object do not move.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import torch

from ugg.errors import BadInput
from ugg.hand.geometry import points_in_world, surface_points
from ugg.hand.kinematics import forward_kinematics, kinematic_tree, split_pose
from ugg.hand.registry import Hand


@dataclass(frozen=True)
class SqueezeParams:
    """Parameters of the squeeze; recorded with the trial labels.

    depth: metres each contact point is pushed along the inward object normal.
    method: ``"dls"`` (damped least squares) or ``"gradient"`` (DexGraspNet).
    damping: added to the diagonal of J^T J (``"dls"``), in m^2.
    gradient_gain: dq = gradient_gain * J^T e for ``"gradient"``, rad^2/m^2.
    max_joint_step: largest change of any joint, rad.
    contact_threshold: a link touches when its contact point is closer than this (m).
        DexGraspNet used 1 mm against the exact mesh; with a 2048-point cloud the
        point-to-plane distance is coarser, and 2 mm finds about ten touching
        links per DexGraspNet grasp (eight at 1 mm, thirteen at 5 mm).
    hand_points: surface samples on the hand searched for contact points
        (1024: about 6 mm apart).
    """

    depth: float = 0.005
    method: Literal["dls", "gradient"] = "dls"
    damping: float = 1e-4
    gradient_gain: float = 1000.0
    max_joint_step: float = 0.15
    contact_threshold: float = 0.002
    hand_points: int = 1024

    def __post_init__(self):
        if self.method not in ("dls", "gradient"):
            raise BadInput(f"unknown squeeze method {self.method!r}")


class Contacts(NamedTuple):
    """Per hand and link (B, L): the contact point in the world (B, L, 3) and in its link's
    frame, the outward object normal there (B, L, 3), its signed distance to the object
    (B, L; negative inside; inf for links without geometry, whose other fields are
    meaningless), and whether the link touches (B, L; never the palm)."""

    point: torch.Tensor
    point_in_link: torch.Tensor
    normal: torch.Tensor
    distance: torch.Tensor
    touching: torch.Tensor


def _nearest(queries: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Index (B, P) of the nearest of points (N, 3) for each query (B, P, 3).

    A KD-tree over the object's points (``scipy.spatial.cKDTree``, exact
    Euclidean distances): about 30x faster than the all-pairs distance matrix
    it replaced, which was most of a trial's preparation, and the same indices
    (checked against brute force in the tests, and the same trial labels on
    the DexGraspNet sample, benchmarks/README.md).
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(points.detach().cpu().numpy())
    _, index = tree.query(queries.detach().reshape(-1, 3).cpu().numpy())
    return torch.from_numpy(np.asarray(index, np.int64)).to(queries.device).reshape(queries.shape[:-1])


@torch.no_grad()
def find_contacts(
    hand: Hand,
    pose: torch.Tensor,
    object_points: torch.Tensor,
    object_normals: torch.Tensor,
    params: SqueezeParams = SqueezeParams(),
) -> Contacts:
    """Each finger link's contact point on hands (B, hand.pose_dim) against an object given as surface
    points (N, 3) with unit outward normals (N, 3), all in the world frame and of the
    pose's dtype and device."""
    samples = surface_points(hand, params.hand_points)
    frames = forward_kinematics(hand, pose)
    world, _ = points_in_world(frames, samples)
    nearest = _nearest(world, object_points)
    normal = object_normals[nearest]
    distance = ((world - object_points[nearest]) * normal).sum(-1)

    n_links = frames.translation.shape[-2]
    link = torch.tensor(samples.link, device=pose.device)
    member = link[None, :] == torch.arange(n_links, device=pose.device)[:, None]  # (L, P)
    # Per link, the sample with the smallest signed distance (deepest, or nearest outside).
    per_link, best = torch.where(member, distance[:, None, :], torch.inf).min(dim=-1)
    has_samples = member.any(dim=-1)
    gather3 = best[..., None].expand(-1, -1, 3)
    touching = has_samples & (per_link < params.contact_threshold)
    touching[:, 0] = False  # the palm is not moved by finger joints
    return Contacts(
        point=world.gather(1, gather3),
        point_in_link=torch.tensor(samples.points, dtype=pose.dtype, device=pose.device)[best],
        normal=normal.gather(1, gather3),
        distance=per_link,
        touching=touching,
    )


def contact_jacobian(hand: Hand, pose: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """d(world point)/d(joint angles) (B, L, 3, J) of one point fixed to each link, given in
    the world (B, L, 3) at hand poses (B, hand.pose_dim). Joint k turns link k + 1 and everything
    below it about its world axis through the link's origin."""
    tree = kinematic_tree(hand, pose.device, pose.dtype)
    frames = forward_kinematics(hand, pose)
    axis = (frames.rotation[:, 1:] @ tree.axis[..., None]).squeeze(-1)  # (B, J, 3)
    anchor = frames.translation[:, 1:]  # (B, J, 3)
    lever = points[:, :, None, :] - anchor[:, None, :, :]  # (B, L, J, 3)
    columns = torch.linalg.cross(axis[:, None].expand_as(lever), lever, dim=-1)
    return (columns * tree.moves[None, :, :, None]).transpose(-2, -1)


@torch.no_grad()
def squeeze(
    hand: Hand,
    pose: torch.Tensor,
    object_points: torch.Tensor,
    object_normals: torch.Tensor,
    params: SqueezeParams = SqueezeParams(),
) -> torch.Tensor:
    """Squeezed joint angles (B, J) for hands (B, hand.pose_dim) grasping an object given as surface
    points (N, 3) with unit outward normals (N, 3), world frame, of the pose's dtype and
    device. See the module docstring."""
    contacts = find_contacts(hand, pose, object_points, object_normals, params)
    _, _, joints = split_pose(hand, pose)
    jacobian = contact_jacobian(hand, pose, contacts.point) * contacts.touching[..., None, None]
    displacement = -params.depth * contacts.normal * contacts.touching[..., None]
    jacobian = jacobian.flatten(1, 2)  # (B, 3L, J)
    jt_e = (jacobian.transpose(1, 2) @ displacement.flatten(1, 2)[..., None]).squeeze(-1)
    if params.method == "dls":
        eye = torch.eye(joints.shape[-1], dtype=pose.dtype, device=pose.device)
        step = torch.linalg.solve(jacobian.transpose(1, 2) @ jacobian + params.damping * eye, jt_e)
    else:
        step = params.gradient_gain * jt_e
    step = step.clamp(-params.max_joint_step, params.max_joint_step)
    lower = torch.tensor(hand.joint_lower, dtype=pose.dtype, device=pose.device)
    upper = torch.tensor(hand.joint_upper, dtype=pose.dtype, device=pose.device)
    return torch.minimum(torch.maximum(joints + step, lower), upper)
