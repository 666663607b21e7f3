"""Surface samples, contact candidates and display meshes, checked against the primitives."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ugg.hand.distance import primitive_signed_distances
from ugg.hand.geometry import (
    HandPoints,
    contact_candidates,
    keypoints,
    points_in_world,
    primitives,
    surface_points,
    visual_mesh,
    visual_meshes,
)
from ugg.hand.kinematics import forward_kinematics
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")
PALMAR_DIRECTION = SHADOW.spec.palmar_directions

PRIMS = primitives(SHADOW, torch.device("cpu"), torch.float64)
FLAT_HAND = torch.tensor([[0, 0, 0, 1, 0, 0, 0, 1, 0] + [0] * 22], dtype=torch.float64)


def own_link_distance(points: np.ndarray, links: np.ndarray) -> np.ndarray:
    """Inside-positive distance of link-frame points to the union of their own link's primitives."""
    world, _ = points_in_world(forward_kinematics(SHADOW, FLAT_HAND), HandPoints(points, np.zeros_like(points), links))
    distances = primitive_signed_distances(SHADOW, FLAT_HAND, world)[0]
    own = torch.tensor(links)[:, None] == PRIMS.link[None, :]
    return torch.where(own, distances, -torch.inf).amax(-1).numpy()


def test_surface_points_lie_on_their_links_surface_with_outward_normals():
    samples = surface_points(SHADOW, 2000, seed=3)
    assert samples.points.shape == (2000, 3) and samples.normals.shape == (2000, 3)
    np.testing.assert_allclose(own_link_distance(samples.points, samples.link), 0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(samples.normals, axis=1), 1, atol=1e-12)
    stepped_out = own_link_distance(samples.points + 1e-4 * samples.normals, samples.link)
    np.testing.assert_allclose(stepped_out, -1e-4, atol=1e-9)
    assert np.all(np.diff(samples.link) >= 0), "sorted by link"


def test_surface_points_skip_faces_inside_the_link():
    # The palm's two boxes share a face at x = -0.021; points there are inside the palm.
    samples = surface_points(SHADOW, 4000, seed=0)
    palm = samples.points[samples.link == 0]
    shared_face = np.isclose(palm[:, 0], -0.021, atol=1e-9) & (palm[:, 2] < 0.039 - 1e-6) & (
        np.abs(palm[:, 1]) < 0.0111 - 1e-6
    )
    assert len(palm) > 0 and not shared_face.any()


def test_surface_points_are_seeded_and_area_uniform():
    first, again, other = surface_points(SHADOW, 1500, seed=5), surface_points(SHADOW, 1500, seed=5), surface_points(SHADOW, 1500, seed=6)
    np.testing.assert_array_equal(first.points, again.points)
    assert not np.array_equal(first.points, other.points)
    # Each thumb-distal capsule holds about its share of the surface area.
    cap = PRIMS.names.index("robot0:C_thdistal")
    radius, half = PRIMS.radius[cap].item(), PRIMS.half_length[cap].item()
    samples = surface_points(SHADOW, 20000, seed=1)
    thumb_tip_share = np.mean(samples.link == SHADOW.link_names.index("robot0:thdistal"))
    all_area = np.sum(
        [4 * np.pi * r * (h + r) for r, h in zip(PRIMS.radius[: PRIMS.n_capsules], PRIMS.half_length[: PRIMS.n_capsules])]
    ) + np.sum([8 * (x * y + y * z + x * z) for x, y, z in PRIMS.half_extent[PRIMS.n_capsules :].tolist()])
    # The palm boxes' shared face and the union removal make the true total a little smaller.
    assert thumb_tip_share == pytest.approx(4 * np.pi * radius * (half + radius) / all_area, rel=0.15)


def test_contact_candidates_on_the_palmar_side_of_phalanges():
    candidates = contact_candidates(SHADOW, per_link=10, seed=0)
    names = {SHADOW.link_names[link] for link in candidates.link}
    assert names == set(PALMAR_DIRECTION) and len(candidates.points) == 10 * len(PALMAR_DIRECTION)
    np.testing.assert_allclose(own_link_distance(candidates.points, candidates.link), 0, atol=1e-12)
    palmar = np.array([PALMAR_DIRECTION[SHADOW.link_names[link]] for link in candidates.link])
    assert np.all((candidates.normals * palmar).sum(1) >= np.cos(np.pi / 4) - 1e-12)


def test_keypoints_are_the_palm_origin_the_primitive_centres_then_the_fingertips():
    points = keypoints(SHADOW)
    n_primitives = len(PRIMS.names)
    assert len(points.points) == 1 + n_primitives + 5
    assert points.link[0] == 0 and not points.points[0].any()
    # Centres: deepest inside their own primitive (a capsule's radius, a box's smallest half extent).
    depth = own_link_distance(points.points[1 : 1 + n_primitives], points.link[1 : 1 + n_primitives])
    assert np.all(depth > 0.007)
    # Tips: on the surface of the distal capsules, at their far end along the finger.
    tips, tip_links = points.points[1 + n_primitives :], points.link[1 + n_primitives :]
    assert {SHADOW.link_names[link] for link in tip_links} == {f"robot0:{f}distal" for f in ("ff", "mf", "rf", "lf", "th")}
    np.testing.assert_allclose(own_link_distance(tips, tip_links), 0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(points.normals, axis=1), 1)
    tip_directions = points.normals[1 + n_primitives :]
    assert all(tuple(d) == PALMAR_DIRECTION[SHADOW.link_names[link]] for d, link in zip(tip_directions, tip_links))
    assert not points.points.flags.writeable


def test_display_meshes_sit_on_the_collision_geometry():
    meshes = visual_meshes(SHADOW)
    assert set(meshes) == set(SHADOW.link_names) - {"robot0:thbase", "robot0:thhub"}
    for name, mesh in meshes.items():
        link = SHADOW.link_names.index(name)
        if not (PRIMS.link == link).any():
            continue  # knuckles: display only
        distance = own_link_distance(np.asarray(mesh.vertices), np.full(len(mesh.vertices), link))
        # A wrong scale (mm vs m) or a dropped geom offset puts most vertices centimetres away.
        assert np.median(np.abs(distance)) < 0.003, name


def test_display_mesh_of_a_posed_hand_follows_the_pose():
    shifted = FLAT_HAND.clone()
    shifted[0, :3] = torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64)
    at_origin, moved = visual_mesh(SHADOW, forward_kinematics(SHADOW, FLAT_HAND)), visual_mesh(SHADOW, forward_kinematics(SHADOW, shifted))
    assert len(moved.vertices) == sum(len(mesh.vertices) for mesh in visual_meshes(SHADOW).values())
    np.testing.assert_allclose(moved.vertices - at_origin.vertices, np.broadcast_to([0.1, -0.2, 0.3], moved.vertices.shape), atol=1e-12)
