"""Objects and grasps for the trial tests: a sphere with hand-built controls, and the DexGraspNet sample."""

from __future__ import annotations

import numpy as np
import pytest

from ugg.conventions import POSE_JOINTS, POSE_ROT6D, POSE_TRANSLATION
from ugg.reference_data import DEXGRASPNET_SAMPLE, MISSING
from workers.trials.calibration import instance_from_parts
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

SPHERE_RADIUS_M = 0.03
#: Palm box half-thickness (MJCF C_palm0): the palmar face lies at y = -this in the palm frame.
PALM_HALF_THICKNESS_M = 0.0111
#: Where the sphere's centre sits in the palm frame: against the palmar face, below the knuckles.
SPHERE_IN_PALM = np.array([0.005, -(PALM_HALF_THICKNESS_M + SPHERE_RADIUS_M + 0.002), 0.07])
#: A thumb in opposition across the sphere (THJ4 THJ3 THJ2 THJ1 THJ0), found by a grid search over
#: the thumb's joint ranges for the configuration whose distal phalanx just touches the sphere.
OPPOSED_THUMB = (0.598, 0.698, 0.0, -0.524, -1.571)
#: The palm frame's +y points away from the palmar side, out of any grasp.
PALM_BACK_AXIS = 1


def _palm_axis(poses: np.ndarray, axis: int) -> np.ndarray:
    from ugg.hand.rotations import rot6d_to_matrix

    return rot6d_to_matrix(poses[:, POSE_ROT6D].astype(np.float64))[:, :, axis]


def moved_back(poses: np.ndarray, distance_m: float) -> np.ndarray:
    """The poses with the palm moved ``distance_m`` along its back (+y), away from the grasp
    (negative: into it)."""
    out = np.array(poses, dtype=np.float64, copy=True)
    out[:, POSE_TRANSLATION] += distance_m * _palm_axis(out, PALM_BACK_AXIS)
    return out


@pytest.fixture(scope="session")
def sphere():
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=SPHERE_RADIUS_M)
    return instance_from_parts("sphere", [(mesh.vertices, mesh.faces)])


def _finger_distance(poses: np.ndarray, points, finger: str) -> np.ndarray:
    """Deepest signed distance (inside positive) of the sphere's points into one finger's
    primitives, for each of the poses (B, 31)."""
    import torch

    from ugg.hand.distance import primitive_signed_distances
    from ugg.hand.geometry import primitives

    names = primitives(SHADOW, torch.device("cpu"), torch.float64).names
    columns = [i for i, name in enumerate(names) if name.startswith(f"robot0:C_{finger}")]
    distances = primitive_signed_distances(SHADOW, torch.from_numpy(poses), points)
    return distances[:, :, columns].amax(dim=(1, 2)).numpy()


@pytest.fixture(scope="session")
def power_grasp(sphere) -> np.ndarray:
    """An enveloping grasp of the sphere (31,): the sphere against the palm, first, middle and ring
    fingers each flexed (J2 = J1 = J0) until they touch it, the thumb opposed across it."""
    import torch


    index = {name.split(":")[1]: k for k, name in enumerate(SHADOW.joint_names)}
    pose = np.zeros(SHADOW.pose_dim)
    pose[POSE_TRANSLATION] = -SPHERE_IN_PALM  # the object (sphere) frame is the world
    pose[POSE_ROT6D] = [1, 0, 0, 0, 1, 0]
    for name, angle in zip(("THJ4", "THJ3", "THJ2", "THJ1", "THJ0"), OPPOSED_THUMB):
        pose[POSE_JOINTS.start + index[name]] = angle
    points = torch.from_numpy(sphere.points)
    angles = np.arange(0.0, 1.571, 0.01)
    for finger in ("ff", "mf", "rf"):
        trials = np.repeat(pose[None], len(angles), axis=0)
        for phalanx in ("J2", "J1", "J0"):
            trials[:, POSE_JOINTS.start + index[finger.upper() + phalanx]] = angles
        touching = np.flatnonzero(_finger_distance(trials, points, finger) >= -0.0005)
        assert touching.size, f"{finger} never reaches the sphere"
        pose = trials[touching[0]]
    for finger in ("ff", "mf", "rf", "th"):
        assert abs(_finger_distance(pose[None], points, finger)[0]) < 0.001, f"{finger} does not touch the sphere"
    return pose


@pytest.fixture(scope="session")
def dexgraspnet():
    """The DexGraspNet sample as CalibrationSets; the tests that need it skip where it is absent."""
    if not (DEXGRASPNET_SAMPLE / "dataset").is_dir():
        pytest.skip(MISSING)
    from workers.trials.calibration import load_dexgraspnet_sample

    return load_dexgraspnet_sample()


def dexgraspnet_subsample(sets, every: int):
    """Every ``every``-th grasp of each set, as (set, poses) pairs with at least one grasp."""
    return [(s, s.poses[::every]) for s in sets if len(s.poses[::every])]
