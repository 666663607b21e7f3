"""Signed distance to the hand and the penetration, limit and contact energies built on it.

Sign convention: INSIDE POSITIVE. The hand's signed distance at a point is the
maximum over its collision primitives of the primitive's signed distance (the
union), computed analytically for capsules and boxes; for a convex mesh it is
minus the largest excess over its face planes, exact inside the mesh (so
penetration depths are exact) and a lower bound on the gap outside (exact where
the nearest feature is a face). All functions take the hand first, are
differentiable in torch, batched over hands, and follow the dtype and device
of the pose. Distances are in metres; points are in the world (object) frame.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
import torch

from ugg.hand.geometry import HandPoints, Primitives, points_in_world, primitive_frames, primitives, surface_points
from ugg.hand.kinematics import LinkFrames, link_frames_in_palm, split_pose, to_palm_frame
from ugg.hand.registry import Hand


def capsule_signed_distance(local: torch.Tensor, radius: torch.Tensor, half_length: torch.Tensor) -> torch.Tensor:
    """Inside-positive distance of capsule-frame points (..., 3): radius minus the distance to
    the segment z in [-half_length, half_length]."""
    along_axis = torch.clamp(local[..., 2], -half_length, half_length)
    from_segment = local - torch.nn.functional.pad(along_axis[..., None], (2, 0))
    return radius - torch.linalg.vector_norm(from_segment, dim=-1)


def box_signed_distance(local: torch.Tensor, half_extent: torch.Tensor) -> torch.Tensor:
    """Inside-positive distance of box-frame points (..., 3) to the box |x_i| <= half_extent_i."""
    excess = local.abs() - half_extent
    return -(torch.linalg.vector_norm(torch.relu(excess), dim=-1) + torch.clamp(excess.amax(dim=-1), max=0))


def mesh_signed_distance(local: torch.Tensor, planes: torch.Tensor) -> torch.Tensor:
    """Inside-positive distance of mesh-frame points (..., 3) to the convex mesh n . x <= d of its
    face planes (..., P, 4), broadcast against the points' leading dimensions: minus the largest
    plane excess (exact inside, a lower bound on the gap outside)."""
    excess = (local[..., None, :] * planes[..., :3]).sum(-1) - planes[..., 3]
    return -excess.amax(dim=-1)


def _kind_distances(local: torch.Tensor, prims: Primitives) -> torch.Tensor:
    """Inside-positive distances (..., G) of points (..., G, 3) given in each primitive's frame."""
    capsules, meshes = prims.n_capsules, prims.n_meshes
    boxes_end = len(prims.names) - meshes
    parts = [
        capsule_signed_distance(local[..., :capsules, :], prims.radius[:capsules], prims.half_length[:capsules]),
        box_signed_distance(local[..., capsules:boxes_end, :], prims.half_extent[capsules:boxes_end]),
    ]
    if meshes:
        parts.append(mesh_signed_distance(local[..., boxes_end:, :], prims.planes))
    return torch.cat(parts, dim=-1)


def selected_distance(local: torch.Tensor, prims: Primitives, prim: torch.Tensor) -> torch.Tensor:
    """Inside-positive distances (...,) of points (..., 3) in the frames of primitives ``prim`` (...,)
    (indices, broadcast against the points' leading dimensions)."""
    distance = torch.where(
        prims.is_capsule[prim],
        capsule_signed_distance(local, prims.radius[prim], prims.half_length[prim]),
        box_signed_distance(local, prims.half_extent[prim]),
    )
    if prims.n_meshes:
        first_mesh = len(prims.names) - prims.n_meshes
        mesh_index = (prim - first_mesh).clamp(min=0)
        distance = torch.where(prims.is_mesh[prim], mesh_signed_distance(local, prims.planes[mesh_index]), distance)
    return distance


def placed_primitive_distances(points: torch.Tensor, frames: LinkFrames, prims: Primitives) -> torch.Tensor:
    """Inside-positive distances (B, N, G) from points (B, N, 3) to primitives placed at frames (B, G, ...).

    Points and frames are in one frame (``primitive_frames`` of palm-frame link
    frames and palm-frame points, say): callers that place the primitives once
    reuse them across queries.
    """
    batch, count = frames.rotation.shape[:2]
    # One matmul takes the points into every primitive frame: x_local = R^T (x - t).
    stacked_rotation = frames.rotation.transpose(-3, -2).reshape(batch, 3, 3 * count)
    offset = (frames.translation[..., None, :] @ frames.rotation).reshape(batch, 1, 3 * count)
    local = (points @ stacked_rotation - offset).reshape(*points.shape[:-1], count, 3)
    return _kind_distances(local, prims)


@torch.no_grad()
def approximate_primitive_distances(points: torch.Tensor, frames: LinkFrames, prims: Primitives) -> torch.Tensor:
    """``placed_primitive_distances`` (B, N, G) without autograd, written for speed, to
    within rounding of an expanded square (see ``_approximate_capsule_and_box_distances``)."""
    return torch.cat(_approximate_capsule_and_box_distances(points, frames, prims), dim=-1)


def _placed_mesh_distances(points: torch.Tensor, frames: LinkFrames, prims: Primitives) -> torch.Tensor:
    """Inside-positive distances (B, N, M) from points (B, N, 3) to the convex meshes placed at the
    last M of ``frames`` (B, G, ...)."""
    first = len(prims.names) - prims.n_meshes
    rotation, translation = frames.rotation[:, first:], frames.translation[:, first:]
    # Each plane in the points' frame: n' = R n, d' = d + n' . t.
    normal = (rotation[:, :, None] @ prims.planes[None, ..., :3, None]).squeeze(-1)  # (B, M, P, 3)
    offset = prims.planes[None, ..., 3] + (normal * translation[:, :, None, :]).sum(-1)  # (B, M, P)
    excess = torch.einsum("bnk,bmpk->bnmp", points, normal) - offset[:, None]
    return -excess.amax(dim=-1)


def _approximate_capsule_and_box_distances(
    points: torch.Tensor, frames: LinkFrames, prims: Primitives
) -> tuple[torch.Tensor, torch.Tensor]:
    """Inside-positive distances (B, N, C) to the capsules and (B, N, K + M) to the boxes and the
    convex meshes, fast.

    One matmul of the points in homogeneous form gives every capsule's axial
    coordinate and squared centre distance, and every box-frame coordinate; the
    capsule distances follow from those in place, with no (B, N, G, 3)
    intermediate. The expanded square |x|^2 - 2 c.x + |c|^2 loses a few
    ulp(|x|^2 + |c|^2) to cancellation, δ ≈ 1e-7 m² in float32 for points and
    capsules within half a metre of the frame's origin: a capsule distance is
    off by at most δ / (2 × the distance to its axis), so by micrometres for
    points a centimetre from the axis and at most sqrt(δ) (a third of a
    millimetre) for points on it, which are deep inside.
    """
    capsules = prims.n_capsules
    boxes_end = len(prims.names) - prims.n_meshes
    axis = frames.rotation[:, :capsules, :, 2]  # (B, C, 3)
    centre = frames.translation[:, :capsules]
    box_rotation = frames.rotation[:, capsules:boxes_end]  # (B, K, 3, 3)
    box_offset = -(frames.translation[:, capsules:boxes_end, None, :] @ box_rotation).squeeze(-2)  # (B, K, 3)
    # Columns: axial coordinate a.x - a.c, then -2 c.x + |c|^2, then R^T x - R^T t for each box.
    weights = torch.cat(
        [
            torch.cat([axis, -(axis * centre).sum(-1, keepdim=True)], dim=-1).transpose(1, 2),
            torch.cat([-2 * centre, (centre * centre).sum(-1, keepdim=True)], dim=-1).transpose(1, 2),
            torch.cat([box_rotation.transpose(-3, -2).flatten(-2), box_offset.flatten(-2)[:, None, :]], dim=1),
        ],
        dim=-1,
    )  # (B, 4, 2C + 3K)
    projected = torch.cat([points, torch.ones_like(points[..., :1])], dim=-1) @ weights
    along_axis = projected[..., :capsules]
    squared = projected[..., capsules : 2 * capsules].add_((points * points).sum(-1, keepdim=True))
    beyond_segment = torch.clamp(along_axis, -prims.half_length[:capsules], prims.half_length[:capsules]).sub_(along_axis)
    squared.addcmul_(along_axis, along_axis, value=-1).addcmul_(beyond_segment, beyond_segment)
    capsule_distance = prims.radius[:capsules] - squared.clamp_(min=0).sqrt_()

    local = projected[..., 2 * capsules :].unflatten(-1, (-1, 3))
    box_distance = box_signed_distance(local, prims.half_extent[capsules:boxes_end])
    if prims.n_meshes:
        # Convex meshes count with the boxes: both are "flat" primitives after the capsules.
        box_distance = torch.cat([box_distance, _placed_mesh_distances(points, frames, prims)], dim=-1)
    return capsule_distance, box_distance


@torch.no_grad()
def _deepest_primitive(points: torch.Tensor, frames: LinkFrames, prims: Primitives) -> torch.Tensor:
    """Index (B, N) of the primitive with the largest inside-positive distance at each point.

    Only an index is needed, so the distances are ``approximate_primitive_distances``:
    their rounding can only swap primitives whose distances agree to well under
    a micrometre; the caller recomputes the chosen one exactly.
    """
    capsule_distance, box_distance = _approximate_capsule_and_box_distances(points, frames, prims)
    if capsule_distance.shape[-1] == 0:
        return box_distance.argmax(dim=-1)
    if box_distance.shape[-1] == 0:
        return capsule_distance.argmax(dim=-1)
    capsule_best, capsule_index = capsule_distance.max(dim=-1)
    box_best, box_index = box_distance.max(dim=-1)
    return torch.where(box_best > capsule_best, box_index + prims.n_capsules, capsule_index)


def placed_union_distance(points: torch.Tensor, frames: LinkFrames, prims: Primitives, budget: int = 1 << 20) -> torch.Tensor:
    """Inside-positive distance (B, N) from points (B, N, 3) to the union of primitives at frames
    (both in one frame, as for ``placed_primitive_distances``).

    The union's value and gradient at a point are those of the primitive with the
    largest distance there. That primitive is found without autograd, in chunks
    of hands small enough (``budget`` point-primitive pairs) to stay in cache;
    only its distance is then computed with autograd, so the backward pass costs
    O(B N) instead of O(B N G).
    """
    per_chunk = max(1, budget // (points.shape[1] * frames.rotation.shape[1]))
    deepest = torch.cat(
        [
            _deepest_primitive(chunk, LinkFrames(rotation, translation), prims)
            for chunk, rotation, translation in zip(
                points.split(per_chunk), frames.rotation.split(per_chunk), frames.translation.split(per_chunk)
            )
        ]
    )
    hand = torch.arange(points.shape[0], device=points.device)[:, None]
    rotation = frames.rotation[hand, deepest]
    local = ((points - frames.translation[hand, deepest])[..., None, :] @ rotation).squeeze(-2)
    return selected_distance(local, prims, deepest)


class HandPlacement(NamedTuple):
    """What the distance terms need of hands (B, D), computed once: the palm's ``translation``
    (B, 3) and ``rotation`` (B, 3, 3) in the object (world) frame, the ``joints`` (B, J), and
    the ``links`` (B, L, ...) and collision primitives' ``frames`` (B, G, ...) in the palm frame."""

    translation: torch.Tensor
    rotation: torch.Tensor
    joints: torch.Tensor
    links: LinkFrames
    frames: LinkFrames


def hand_placement(hand: Hand, pose: torch.Tensor, prims: Primitives) -> HandPlacement:
    """The palm, link and primitive frames of hands (B, hand.pose_dim), differentiable in the pose:
    one forward kinematics pass for every term evaluated on it."""
    translation, rotation, joints = split_pose(hand, pose)
    links = link_frames_in_palm(hand, joints)
    return HandPlacement(translation, rotation, joints, links, primitive_frames(links, prims))


def _palm_frame_inputs(hand: Hand, pose: torch.Tensor, points: torch.Tensor):
    _, _, joints = split_pose(hand, pose)
    prims = primitives(hand, pose.device, pose.dtype)
    return to_palm_frame(hand, pose, points), primitive_frames(link_frames_in_palm(hand, joints), prims), prims


def primitive_signed_distances(hand: Hand, pose: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Inside-positive distances (B, N, G) from world points (B, N, 3) or (N, 3) to each
    collision primitive of hands (B, D); G follows ``geometry.primitives(hand, ...).names``."""
    return placed_primitive_distances(*_palm_frame_inputs(hand, pose, points))


def hand_signed_distance(hand: Hand, pose: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Inside-positive signed distance (B, N) from world points (B, N, 3) or (N, 3) to hands
    (B, D): the maximum over primitives of ``primitive_signed_distances``."""
    return placed_union_distance(*_palm_frame_inputs(hand, pose, points))


def max_penetration(hand: Hand, pose: torch.Tensor, object_points: torch.Tensor) -> torch.Tensor:
    """Deepest object point inside each hand (B,), metres, 0 when none is inside (DESIGN §4)."""
    return torch.clamp(hand_signed_distance(hand, pose, object_points).amax(dim=-1), min=0)


def pen_sum(hand: Hand, pose: torch.Tensor, object_points: torch.Tensor) -> torch.Tensor:
    """DexGraspNet's E_pen (B,): the sum over object points of their depth inside the hand."""
    return torch.relu(hand_signed_distance(hand, pose, object_points)).sum(dim=-1)


def anchor_distance(hand: Hand, pose: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Unsigned distance (B, K) from contact anchors (B, K, 3) or (K, 3) to the hand surface (the
    paper's contact loss term before summing): the depth for anchors inside the hand, the gap outside."""
    prims = primitives(hand, pose.device, pose.dtype)
    return placed_anchor_distance(hand_placement(hand, pose, prims), anchors, prims)


def placed_anchor_distance(placement: HandPlacement, anchors: torch.Tensor, prims: Primitives) -> torch.Tensor:
    """``anchor_distance`` (B, K) for hands already placed (``hand_placement``), so that a caller
    evaluating several terms of one pose runs the forward kinematics once."""
    palm_anchors = (anchors - placement.translation[..., None, :]) @ placement.rotation
    return placed_union_distance(palm_anchors, placement.frames, prims).abs()


def joint_limit_violation(hand: Hand, joints: torch.Tensor) -> torch.Tensor:
    """DexGraspNet's E_joints (B,): summed radians by which joints (B, J) exceed their limits."""
    lower = torch.tensor(hand.joint_lower, dtype=joints.dtype, device=joints.device)
    upper = torch.tensor(hand.joint_upper, dtype=joints.dtype, device=joints.device)
    return (torch.relu(joints - upper) + torch.relu(lower - joints)).sum(dim=-1)


@functools.lru_cache(maxsize=16)
def _geometric_parents(hand: Hand) -> np.ndarray:
    """For each link, the nearest link above it that carries collision geometry (-1: none)."""
    links = hand.description.links
    has_geometry = {primitive.link for primitive in hand.description.primitives}
    parents = np.full(len(links), -1)
    for index, link in enumerate(links):
        parent = link.parent
        while parent >= 0 and parent not in has_geometry:
            parent = links[parent].parent
        parents[index] = parent
    return parents


def self_collision_pairs(hand: Hand, point_links: np.ndarray, device: torch.device) -> torch.Tensor:
    """(P, G) mask of the (hand point, primitive) pairs that count as self-penetration.

    Excluded: a point against its own link, and against the nearest link with
    geometry above or below it in the tree: those overlap at the joint by design
    (a middle phalanx's base sits inside the proximal's end cap; the proximal
    capsules reach 2 mm into the palm box).
    """
    primitive_links = primitives(hand, torch.device("cpu"), torch.float64).link.numpy()
    parents = _geometric_parents(hand)
    point_links = np.asarray(point_links)[:, None]
    counted = (
        (point_links != primitive_links)
        & (parents[point_links] != primitive_links)
        & (point_links != parents[primitive_links])
    )
    for first, second in hand.description.excluded_pairs:
        counted &= ~(((point_links == first) & (primitive_links == second)) | ((point_links == second) & (primitive_links == first)))
    return torch.as_tensor(counted, device=device)


def self_penetration(hand: Hand, pose: torch.Tensor, hand_points: HandPoints | None = None) -> torch.Tensor:
    """Self-penetration energy (B,), metres: the summed depth of hand surface points inside
    primitives of other links (same link and adjacent links excluded, see
    ``self_collision_pairs``). Zero for any pose without interpenetration.

    DexGraspNet penalises pairs of keypoints closer than 2 cm; measuring the depth
    of surface points against the analytic primitives instead is exact (zero on
    every collision-free pose) and needs no hand-picked keypoints.
    ``hand_points`` defaults to ``surface_points(hand, 512)``.
    """
    hand_points = surface_points(hand, 512) if hand_points is None else hand_points
    _, _, joints = split_pose(hand, pose)
    frames = link_frames_in_palm(hand, joints)
    prims = primitives(hand, pose.device, pose.dtype)
    points, _ = points_in_world(frames, hand_points)  # in the palm frame, as the frames are
    depth = torch.relu(placed_primitive_distances(points, primitive_frames(frames, prims), prims))
    counted = self_collision_pairs(hand, hand_points.link, pose.device)
    return (depth * counted).sum(dim=(-2, -1))
