"""Small real objects for the seed tests, normalised as DESIGN §3 says."""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from ugg.conventions import N_POINTS, NORMALISE_MARGIN, POSE_JOINTS, POSE_TRANSLATION
from ugg.objects.instance import ObjectInstance
from ugg.seed.initialization import initial_poses
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")


def object_from_mesh(mesh: trimesh.Trimesh, scale: float, name: str, point_seed: int = 0) -> ObjectInstance:
    """``mesh`` centred on its bounding box, fitted in the 1/1.03 sphere, times ``scale``,
    with ``N_POINTS`` seeded surface samples and their face normals (outward for a closed mesh)."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    vertices = vertices - (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    vertices = vertices / (NORMALISE_MARGIN * np.linalg.norm(vertices, axis=1).max()) * scale
    scaled = trimesh.Trimesh(vertices, np.asarray(mesh.faces), process=False)
    points, faces = trimesh.sample.sample_surface(scaled, N_POINTS, seed=point_seed)
    return ObjectInstance(
        object_id=f"test-{name}",
        name=name,
        scale=scale,
        vertices=scaled.vertices.copy(),
        faces=scaled.faces.copy(),
        parts=((scaled.vertices.copy(), scaled.faces.copy()),),
        points=points.astype(np.float32),
        normals=scaled.face_normals[faces].astype(np.float32),
    )


def box_object(scale: float = 0.08, extents: tuple[float, float, float] = (1.0, 0.6, 0.4)) -> ObjectInstance:
    """A box with the given proportions (its longest diagonal spans 2 × scale / 1.03 m)."""
    return object_from_mesh(trimesh.creation.box(extents=extents), scale, "box")


def random_hand_poses(obj, count: int, seed: int) -> torch.Tensor:
    """Hands around and into ``obj``: the optimiser's starts pulled part of the way to the
    object's centre, joints anywhere in and a little beyond their limits."""
    rng = np.random.default_rng(seed)
    pose = initial_poses(SHADOW, 
        obj, count, rng, hull_inflation_m=0.1, distance_range_m=(0.0, 0.05), tilt_range_rad=(-0.5, 0.5), joint_jitter=0.1
    )
    pose[:, POSE_TRANSLATION] *= rng.uniform(0.2, 1.0, (count, 1))
    pose[:, POSE_JOINTS] = rng.uniform(SHADOW.joint_lower - 0.1, SHADOW.joint_upper + 0.1, (count, len(SHADOW.joint_lower)))
    return torch.as_tensor(pose, dtype=torch.float32)
