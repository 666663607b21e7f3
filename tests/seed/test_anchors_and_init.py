import math

import numpy as np
import torch
import trimesh

from tests.seed.objects import box_object
from ugg.conventions import N_CONTACTS, POSE_JOINTS, POSE_ROT6D, POSE_TRANSLATION
from ugg.hand.distance import anchor_distance
from ugg.hand.geometry import points_in_world, surface_points
from ugg.hand.kinematics import forward_kinematics
from ugg.hand.rotations import rot6d_to_matrix
from ugg.seed.anchors import contact_anchors
from ugg.seed.initialization import initial_poses
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

_INIT = dict(hull_inflation_m=0.1, distance_range_m=(0.0, 0.05), tilt_range_rad=(-math.pi / 6, math.pi / 6), joint_jitter=0.1)


def _identity_hand(count: int = 1) -> torch.Tensor:
    pose = torch.zeros(count, SHADOW.pose_dim)
    pose[:, 3], pose[:, 7] = 1.0, 1.0
    return pose


def test_anchors_are_drawn_among_the_points_within_eta_of_the_hand():
    pose = _identity_hand()
    on_hand, _ = points_in_world(forward_kinematics(SHADOW, pose), surface_points(SHADOW, 64))
    far = torch.rand(500, 3, generator=torch.Generator().manual_seed(0)) * 0.1 + 0.5
    cloud = torch.cat([far, on_hand[0]])
    anchors = contact_anchors(SHADOW, pose, cloud, eta_m=0.005, rng=np.random.default_rng(0))
    assert anchors.shape == (1, N_CONTACTS, 3) and anchors.dtype == np.float32
    assert (anchor_distance(SHADOW, pose, torch.as_tensor(anchors)) <= 0.005).all()
    assert len({tuple(a) for a in anchors[0]}) == N_CONTACTS  # without replacement
    again = contact_anchors(SHADOW, pose, cloud, eta_m=0.005, rng=np.random.default_rng(0))
    other = contact_anchors(SHADOW, pose, cloud, eta_m=0.005, rng=np.random.default_rng(1))
    assert np.array_equal(anchors, again) and not np.array_equal(anchors, other)


def test_without_enough_close_points_the_anchors_are_the_nearest_ones():
    pose = _identity_hand()
    cloud = torch.tensor([[0.0, -0.3 - 0.01 * k, 0.05] for k in range(8)])  # 30 to 37 cm below the palm
    anchors = contact_anchors(SHADOW, pose, cloud, eta_m=0.005, rng=np.random.default_rng(0))
    assert np.allclose(anchors[0], cloud[:N_CONTACTS].numpy())


def test_starting_palms_surround_the_object_face_it_and_respect_the_joint_limits():
    box = box_object()
    poses = initial_poses(SHADOW, box, 32, np.random.default_rng(0), **_INIT)
    assert poses.shape == (32, SHADOW.pose_dim)
    hull = trimesh.convex.convex_hull(box.vertices)
    palm = poses[:, POSE_TRANSLATION]
    closest, distance, _ = trimesh.proximity.closest_point(hull, palm)
    # Radial inflation moves a flat face out by less than its full amount near its edges.
    assert (distance > 0.02).all() and not hull.contains(palm).any()
    # The approach axis (the palm frame's axis that the -60° turn maps to z) points at the hull.
    rotation = rot6d_to_matrix(poses[:, POSE_ROT6D])
    approach = rotation @ SHADOW.spec.palm_in_approach_frame().T[:, 2]
    towards_hull = (closest - palm) / distance[:, None]
    assert ((approach * towards_hull).sum(axis=1) > math.cos(math.radians(60))).all()
    # Spread around the object: starting points in every octant's half-space pair.
    assert (np.sign(palm).min(axis=0) < 0).all() and (np.sign(palm).max(axis=0) > 0).all()
    joints = poses[:, POSE_JOINTS]
    assert (joints >= SHADOW.joint_lower - 1e-6).all() and (joints <= SHADOW.joint_upper + 1e-6).all()
    assert joints.std(axis=0).min() > 0


def test_starting_poses_are_a_function_of_the_rng_state():
    box = box_object()
    first = initial_poses(SHADOW, box, 8, np.random.default_rng(5), **_INIT)
    assert np.array_equal(first, initial_poses(SHADOW, box, 8, np.random.default_rng(5), **_INIT))
    assert not np.array_equal(first, initial_poses(SHADOW, box, 8, np.random.default_rng(6), **_INIT))
