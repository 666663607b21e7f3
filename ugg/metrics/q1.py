"""The epsilon grasp quality Q1 (Ferrari and Canny 1992; DESIGN §7, the paper's appendix "Quality").

Contacts are where the hand's surface comes within ``contact_threshold``
(1 cm) of the object's surface, or lies inside it. The object is its catalogue
surface samples with outward normals: a hand point's distance to the object
is its distance to the tangent plane of the nearest sample (positive outside,
``ugg.seed.object_surface``, as the seed optimiser measures it), and its
contact lies at its projection onto that plane, with that sample's normal.

At each contact, a friction cone of coefficient ``friction`` (μ = 1) is
approximated by ``cone_edges`` (8) unit pushes ``n + μ (cos θ u + sin θ v)``
along the inward normal ``n``, with ``u``, ``v`` tangent; each push ``f`` at
contact point ``x`` gives the wrench ``(f, λ x × f)``, torques taken about
the object frame's origin and weighted by ``torque_weight`` (λ = 10, lengths
in metres). Q1 is the radius of the largest ball centred on the origin inside
the convex hull of all the wrenches (``scipy.spatial.ConvexHull``): the
smallest disturbing wrench the grasp resists. It is 0 when the origin is not
strictly inside the hull, and when the hull is degenerate (fewer than seven
wrenches, or all of them in a lower-dimensional subspace, as for a single
contact or contacts on one line).

``one_per_link`` (default on) keeps one contact per hand link, its deepest
(or nearest) surface point, as UniDexGrasp's evaluation code (``nms``), from
which UGG's Table 1 numbers come, does; off, every hand surface point within
the threshold is a contact. Measured on the DexGraspNet sample in
``tests/metrics/test_q1.py`` and ``benchmarks/README.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ugg.errors import BadInput


@dataclass(frozen=True)
class Q1Params:
    """The settings of Q1 (defaults: DESIGN §7). Lengths in metres."""

    contact_threshold: float = 0.01
    friction: float = 1.0
    cone_edges: int = 8
    torque_weight: float = 10.0
    one_per_link: bool = True
    #: Hand surface samples searched for contacts (``ugg.hand.geometry.surface_points``: ~6 mm apart at 1024).
    hand_points: int = 1024

    def __post_init__(self) -> None:
        if self.cone_edges < 3 or self.friction < 0 or self.contact_threshold < 0 or self.hand_points < 1:
            raise BadInput(f"invalid Q1 params: {self}")


def tangent_frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (K, 3) each, orthogonal to unit ``normals`` (K, 3) and to each other."""
    normals = np.asarray(normals, np.float64)
    # Cross with the coordinate axis least aligned with the normal: never near-parallel.
    axis = np.eye(3)[np.argmin(np.abs(normals), axis=1)]
    u = np.cross(normals, axis)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(normals, u)


def contact_wrenches(points: np.ndarray, normals: np.ndarray, params: Q1Params = Q1Params()) -> np.ndarray:
    """The wrenches (K * cone_edges, 6) of the friction-cone edges at contacts ``points`` (K, 3) whose
    object normals ``normals`` (K, 3) point out of the object (the pushes point in)."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    inward = -np.asarray(normals, np.float64).reshape(-1, 3)
    inward /= np.linalg.norm(inward, axis=1, keepdims=True)
    u, v = tangent_frames(inward)
    theta = 2 * np.pi * np.arange(params.cone_edges) / params.cone_edges
    pushes = inward[:, None, :] + params.friction * (
        np.cos(theta)[None, :, None] * u[:, None, :] + np.sin(theta)[None, :, None] * v[:, None, :]
    )  # (K, E, 3)
    torques = params.torque_weight * np.cross(points[:, None, :], pushes)
    return np.concatenate([pushes, torques], axis=-1).reshape(-1, 6)


def epsilon_quality(points: np.ndarray, normals: np.ndarray, params: Q1Params = Q1Params()) -> float:
    """Q1 of contacts ``points`` (K, 3) with outward object ``normals`` (K, 3), object frame, metres."""
    from scipy.spatial import ConvexHull, QhullError

    wrenches = contact_wrenches(points, normals, params)
    if len(wrenches) <= 6 or np.linalg.matrix_rank(wrenches - wrenches.mean(axis=0), tol=1e-9) < 6:
        return 0.0
    try:
        hull = ConvexHull(wrenches)
    except QhullError:
        return 0.0
    # Facets are a . x + b = 0 with unit outward a; inside every facet: a . 0 + b < 0.
    offsets = hull.equations[:, -1] / np.linalg.norm(hull.equations[:, :-1], axis=1)
    return float(-offsets.max()) if offsets.max() < 0 else 0.0


@dataclass(frozen=True)
class GraspContacts:
    """The contacts of one grasp: object-frame ``points`` (K, 3), outward object ``normals`` (K, 3),
    the hand ``link`` (K,) each came from and its signed ``distance`` (K,) to the object (negative inside)."""

    points: np.ndarray
    normals: np.ndarray
    link: np.ndarray
    distance: np.ndarray


def grasp_contacts(
    poses: np.ndarray, object_points: np.ndarray, object_normals: np.ndarray, params: Q1Params = Q1Params(),
    *, hand,
) -> list[GraspContacts]:
    """The contacts (see the module docstring) of ``hand``'s poses (B, hand.pose_dim) on one object given as
    surface samples (N, 3) with outward normals (N, 3), scaled object frame, metres."""
    import torch

    from ugg.hand.geometry import points_in_world, surface_points
    from ugg.hand.kinematics import forward_kinematics
    from ugg.hand.registry import get_hand
    from ugg.seed.object_surface import ObjectSurface

    hand = get_hand(hand)
    poses = torch.as_tensor(np.asarray(poses, np.float64).reshape(-1, np.shape(poses)[-1]))
    samples = surface_points(hand, params.hand_points)
    with torch.no_grad():
        world, _ = points_in_world(forward_kinematics(hand, poses), samples)
        surface = ObjectSurface(torch.as_tensor(np.asarray(object_points, np.float64)),
                                torch.as_tensor(np.asarray(object_normals, np.float64)))
        query = surface.query(world)
    distance, normal, world = query.distance.numpy(), query.normal.numpy(), world.numpy()
    on_surface = world - distance[..., None] * normal
    out = []
    for b in range(len(world)):
        chosen = np.flatnonzero(distance[b] < params.contact_threshold)
        if params.one_per_link and len(chosen):
            links = samples.link[chosen]
            order = np.lexsort((distance[b, chosen], links))  # by link, deepest first
            first = np.r_[True, links[order][1:] != links[order][:-1]]
            chosen = np.sort(chosen[order[first]])
        out.append(GraspContacts(on_surface[b, chosen], normal[b, chosen], samples.link[chosen], distance[b, chosen]))
    return out


def q1(
    poses: np.ndarray, object_points: np.ndarray, object_normals: np.ndarray, params: Q1Params = Q1Params(),
    *, hand,
) -> np.ndarray:
    """Q1 (B,) of hands ``poses`` (B, hand.pose_dim) on one object (surface samples (N, 3) and outward
    normals (N, 3)). ``hand``: a registered hand or its id."""
    return np.array([
        epsilon_quality(c.points, c.normals, params)
        for c in grasp_contacts(poses, object_points, object_normals, params, hand=hand)
    ])
