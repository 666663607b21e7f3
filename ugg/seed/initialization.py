"""Starting poses for the seed optimizer, placed as DexGraspNet places them.

Each palm starts outside the object's convex hull inflated by
``hull_inflation_m``, at a point ``p`` of that inflated hull (farthest-point
spread, so the batch surrounds the object), looking along ``n``, the direction
from ``p`` to the nearest point of the real hull. The approach direction is
jittered in a cone about ``n`` (tilt, azimuth and roll), the palm is pulled back
along it by a random ``distance``, and the joints are drawn from a normal about
an open hand pose, truncated to the joint limits.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation
from scipy.stats import truncnorm

from ugg.conventions import POSE_JOINTS, POSE_ROT6D, POSE_TRANSLATION
from ugg.hand.registry import Hand
from ugg.objects.instance import ObjectInstance

# The open hand the joints are jittered about and the palm's approach frame are the hand's
# (``Hand.open_joints``, ``Hand.spec.palm_in_approach_frame()``): for the ShadowHand DexGraspNet's
# prior (fingers slightly curled at the middle joint, thumb rotated towards the palm) and a -60°
# turn about the palm's x axis, so the object ends up in front of the palm, under the curled fingers.

#: Dense samples per palm drawn on the inflated hull before the farthest-point pick.
_DENSE_PER_PALM = 100


def open_hand_joints(hand: Hand) -> np.ndarray:
    """The open pose (J,) in ``hand.joint_names`` order, radians (0 for unlisted joints)."""
    return hand.open_joints


def farthest_points(points: np.ndarray, count: int, first: int) -> np.ndarray:
    """Indices of ``count`` points chosen greedily, each the farthest from those chosen, from ``first``."""
    chosen = [first]
    nearest = np.linalg.norm(points - points[first], axis=1)
    for _ in range(count - 1):
        chosen.append(int(nearest.argmax()))
        nearest = np.minimum(nearest, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return np.array(chosen)


def initial_poses(
    hand: Hand,
    obj: ObjectInstance,
    n: int,
    rng: np.random.Generator,
    *,
    hull_inflation_m: float,
    distance_range_m: tuple[float, float],
    tilt_range_rad: tuple[float, float],
    joint_jitter: float,
) -> np.ndarray:
    """``n`` starting hand poses (n, hand.pose_dim) float64 around ``obj``, drawn from ``rng``.

    ``joint_jitter`` is the standard deviation of the joint noise as a fraction
    of each joint's range; distances are in metres, angles in radians.
    """
    hull = trimesh.convex.convex_hull(np.asarray(obj.vertices, dtype=np.float64))
    radial = hull.vertices / np.linalg.norm(hull.vertices, axis=1, keepdims=True)
    inflated = trimesh.convex.convex_hull(hull.vertices + hull_inflation_m * radial)

    dense, _ = trimesh.sample.sample_surface(inflated, _DENSE_PER_PALM * n, seed=rng)
    starts = dense[farthest_points(dense, n, first=int(rng.integers(len(dense))))]
    closest, _, _ = trimesh.proximity.closest_point(hull, starts)
    inward = closest - starts
    inward /= np.linalg.norm(inward, axis=1, keepdims=True)

    # A rotation taking z to the inward direction, then a cone jitter about it.
    towards = Rotation.from_euler(
        "ZXZ",
        np.stack([np.arctan2(inward[:, 1], inward[:, 0]) - np.pi / 2, -np.arccos(np.clip(inward[:, 2], -1, 1)), np.zeros(n)], 1),
    )
    jitter = Rotation.from_euler(
        "ZXZ",
        np.stack([rng.uniform(0, 2 * np.pi, n), rng.uniform(*tilt_range_rad, n), rng.uniform(0, 2 * np.pi, n)], 1),
    )
    approach_frame = (towards * jitter).as_matrix()
    approach = approach_frame[:, :, 2]
    distance = rng.uniform(*distance_range_m, n)
    palm_rotation = approach_frame @ hand.spec.palm_in_approach_frame()

    mean = open_hand_joints(hand)
    lower, upper = hand.joint_lower, hand.joint_upper
    sigma = joint_jitter * (upper - lower)
    joints = truncnorm.rvs(
        (lower - mean) / sigma, (upper - mean) / sigma, loc=mean, scale=sigma, size=(n, len(mean)), random_state=rng
    )

    poses = np.empty((n, hand.pose_dim))
    poses[:, POSE_TRANSLATION] = starts - distance[:, None] * approach
    poses[:, POSE_ROT6D] = np.concatenate([palm_rotation[:, :, 0], palm_rotation[:, :, 1]], axis=1)
    poses[:, POSE_JOINTS] = joints
    return poses
