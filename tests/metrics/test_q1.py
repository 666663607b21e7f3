"""Q1 (epsilon quality) on contacts whose answer is known, on hands far from an object, and on
DexGraspNet's validated grasps (the paper's Table 1 reports Q1 of 0.036 to 0.063 for generated grasps)."""

import numpy as np
import pytest

from ugg.metrics.q1 import Q1Params, contact_wrenches, epsilon_quality, grasp_contacts, q1
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

HALF = np.array([0.03, 0.02, 0.04])  # a box's half extents, metres


def _patch(sign: float, offsets=(-0.01, 0.01)):
    """Four contacts in a square on the box face x = sign * HALF[0], with that face's outward normal."""
    points = np.array([[sign * HALF[0], y, z] for y in offsets for z in offsets])
    return points, np.tile([sign, 0.0, 0.0], (len(points), 1))


def _rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_balanced_antipodal_pinch_of_a_box_has_positive_q1():
    (p1, n1), (p2, n2) = _patch(+1), _patch(-1)
    value = epsilon_quality(np.vstack([p1, p2]), np.vstack([n1, n2]))
    assert 0.0 < value < np.sqrt(2)


def test_q1_does_not_depend_on_how_the_object_is_turned():
    (p1, n1), (p2, n2) = _patch(+1), _patch(-1)
    points, normals = np.vstack([p1, p2]), np.vstack([n1, n2])
    # A quarter turn maps the cones' edges onto edges: exactly the same Q1.
    quarter = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert epsilon_quality(points @ quarter.T, normals @ quarter.T) == pytest.approx(epsilon_quality(points, normals))
    # Any other turn moves the 8 edges relative to the object: Q1 within the polygon's approximation error.
    rotation = _rotation(3)
    assert epsilon_quality(points @ rotation.T, normals @ rotation.T) == pytest.approx(
        epsilon_quality(points, normals), rel=0.1)


def test_a_wider_pinch_resists_more_torque():
    (p1, n1), (p2, n2) = _patch(+1, (-0.005, 0.005)), _patch(-1, (-0.005, 0.005))
    narrow = epsilon_quality(np.vstack([p1, p2]), np.vstack([n1, n2]))
    (p1, n1), (p2, n2) = _patch(+1, (-0.015, 0.015)), _patch(-1, (-0.015, 0.015))
    assert epsilon_quality(np.vstack([p1, p2]), np.vstack([n1, n2])) > narrow > 0


def test_a_single_contact_has_zero_q1():
    points, normals = _patch(+1)
    assert epsilon_quality(points[:1], normals[:1]) == 0.0


def test_two_point_contacts_cannot_resist_a_twist_about_their_axis():
    # Point contacts with friction transmit no torque about the line through them: Q1 = 0.
    points = np.array([[HALF[0], 0, 0], [-HALF[0], 0, 0]])
    normals = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    assert epsilon_quality(points, normals) == 0.0


def test_pushing_from_one_side_only_has_zero_q1():
    points, normals = _patch(+1, (-0.01, 0.0, 0.01))
    assert epsilon_quality(points, normals) == 0.0


def test_cone_edges_are_unit_pushes_plus_friction_with_weighted_torques():
    params = Q1Params()
    wrenches = contact_wrenches(np.array([[0.1, 0, 0]]), np.array([[1.0, 0, 0]]), params)
    assert wrenches.shape == (params.cone_edges, 6)
    np.testing.assert_allclose(wrenches[:, 0], -1.0)  # along the inward normal
    np.testing.assert_allclose(np.linalg.norm(wrenches[:, :3], axis=1), np.sqrt(2))  # mu = 1
    np.testing.assert_allclose(wrenches[:, 3:], 10.0 * np.cross([0.1, 0, 0], wrenches[:, :3]))


def test_a_hand_far_from_the_object_has_no_contacts_and_zero_q1():
    import trimesh

    box = trimesh.creation.box(extents=2 * HALF)
    points, faces = trimesh.sample.sample_surface(box, 2048, seed=0)
    normals = box.face_normals[faces]
    pose = np.zeros(31)
    pose[:3] = [0.5, 0.0, 0.0]
    pose[3:9] = [1, 0, 0, 0, 1, 0]
    assert len(grasp_contacts(pose[None], points, normals, hand=SHADOW)[0].points) == 0
    assert q1(pose[None], points, normals, hand=SHADOW)[0] == 0.0


@pytest.fixture(scope="module")
def sample_sets(dexgraspnet_sample):
    from workers.trials.calibration import load_dexgraspnet_sample

    return [(s, s.poses[::4]) for s in load_dexgraspnet_sample()]


@pytest.fixture(scope="module")
def sample_q1(sample_sets):
    """Q1 of every 4th sample grasp with every link's contact (DESIGN §7) and with the fingertips' only."""

    distal = [i for i, name in enumerate(SHADOW.link_names) if name.endswith("distal")]
    everywhere, fingertips = [], []
    for s, poses in sample_sets:
        for contacts in grasp_contacts(poses, s.obj.points, s.obj.normals, hand=SHADOW):
            everywhere.append(epsilon_quality(contacts.points, contacts.normals))
            tips = np.isin(contacts.link, distal)
            fingertips.append(epsilon_quality(contacts.points[tips], contacts.normals[tips]))
    return np.array(everywhere), np.array(fingertips)


def test_dexgraspnet_grasps_have_q1_of_the_order_of_table_1(sample_q1):
    everywhere, fingertips = sample_q1
    assert len(everywhere) == 125
    # Validated grasps are force-closure grasps: nearly all have Q1 > 0.
    assert np.mean(everywhere > 0) >= 0.95
    # Measured (benchmarks/README.md): 0.22 with every link's contact, 0.05 with the five fingertips'.
    # Table 1 (0.036-0.063) sits at the fingertip figure; the DESIGN §7 definition counts every link.
    assert 0.15 < everywhere.mean() < 0.30
    assert 0.03 < fingertips.mean() < 0.08


def test_dexgraspnet_grasps_moved_10_cm_back_have_zero_q1(sample_sets):
    from workers.trials.calibration import moved_back

    for s, poses in sample_sets[:3]:
        assert (q1(moved_back(poses, 0.10), s.obj.points, s.obj.normals, hand=SHADOW) == 0).all()
