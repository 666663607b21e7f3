"""Synthetic discriminator data with a known rule: success iff the palm is within 3 cm of the object surface.

Objects are random ellipsoids in the scaled object frame (radii 3–9 cm, randomly
rotated); palm translations are placed near their surface so that about half
the rows satisfy the rule. Everything else (rotation, joints, anchors) is drawn
independently of the label, so a model can only score well by comparing the
palm position with the point cloud.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ugg.conventions import N_CONTACTS, POSE_JOINTS, POSE_ROT6D, POSE_TRANSLATION
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

RULE_DISTANCE_M = 0.03


def synthetic_rows(
    n_objects: int,
    grasps_per_object: int,
    n_points: int,
    seed: int,
    *,
    random_labels: bool = False,
    first_object: int = 0,
) -> dict[str, np.ndarray]:
    """Rows of the rule (or, with ``random_labels``, coin-flip labels on the same inputs)."""
    rng = np.random.default_rng(seed)
    points, normals, poses, anchors, labels, object_ids = [], [], [], [], [], []
    for index in range(n_objects):
        directions = rng.normal(size=(n_points, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        radii = rng.uniform(0.03, 0.09, size=3)
        rotation = Rotation.random(random_state=rng)
        cloud = rotation.apply(directions * radii).astype(np.float32)
        # The ellipsoid's outward normal at radii * d is along d / radii (the gradient of |x / radii|^2).
        outward = rotation.apply(directions / radii)
        outward /= np.linalg.norm(outward, axis=1, keepdims=True)
        tree = cKDTree(cloud)
        surface = cloud[rng.integers(0, n_points, grasps_per_object)]
        # Outward-leaning offsets (flipped to the surface point's side of the centre), so
        # that distance from the surface, not depth inside, decides most labels.
        offsets = rng.normal(size=(grasps_per_object, 3))
        offsets /= np.linalg.norm(offsets, axis=1, keepdims=True)
        offsets *= np.sign((offsets * surface).sum(axis=1, keepdims=True))
        palm = surface + offsets * rng.uniform(0.0, 0.08, size=(grasps_per_object, 1))
        distance, _ = tree.query(palm)
        pose = np.zeros((grasps_per_object, 31), dtype=np.float32)
        pose[:, POSE_TRANSLATION] = palm
        matrices = Rotation.random(grasps_per_object, random_state=rng).as_matrix()
        pose[:, POSE_ROT6D] = matrices[:, :, :2].transpose(0, 2, 1).reshape(-1, 6)
        pose[:, POSE_JOINTS] = rng.uniform(SHADOW.joint_lower, SHADOW.joint_upper, size=(grasps_per_object, 22))
        points.append(np.broadcast_to(cloud, (grasps_per_object, n_points, 3)))
        normals.append(np.broadcast_to(outward, (grasps_per_object, n_points, 3)))
        poses.append(pose)
        anchors.append(cloud[rng.integers(0, n_points, (grasps_per_object, N_CONTACTS))])
        labels.append((distance < RULE_DISTANCE_M).astype(np.int64))
        object_ids += [f"object-{first_object + index:04d}"] * grasps_per_object
    rows = {
        "points": np.concatenate(points).astype(np.float32),
        "normals": np.concatenate(normals).astype(np.float32),
        "hand_pose": np.concatenate(poses),
        "anchors": np.concatenate(anchors).astype(np.float32),
        "anchor_mask": rng.random(n_objects * grasps_per_object) < 0.5,
        "label": np.concatenate(labels),
        "object_id": np.array(object_ids),
    }
    if random_labels:
        rows["label"] = rng.integers(0, 2, size=len(rows["label"])).astype(np.int64)
    return rows


def _batches(rows: dict[str, np.ndarray], order: np.ndarray, batch_size: int) -> Iterator[dict]:
    for start in range(0, len(order), batch_size):
        picked = order[start : start + batch_size]
        yield {key: (value[picked] if key != "object_id" else list(value[picked])) for key, value in rows.items()}


def batch_sources(train: dict[str, np.ndarray], validation: dict[str, np.ndarray], batch_size: int, seed: int):
    """``(train_batches, validation_batches)`` as ``train_discriminator`` takes them; shuffles seeded by epoch."""

    def train_batches(epoch: int, rank: int, world_size: int):
        order = np.random.default_rng([seed, epoch]).permutation(len(train["label"]))[rank::world_size]
        return _batches(train, order, batch_size)

    def validation_batches():
        return _batches(validation, np.arange(len(validation["label"])), batch_size)

    return train_batches, validation_batches
