"""Shared fixtures of the hand tests: the DexGraspNet sample (external data, read in place)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

#: DexGraspNet's licence forbids committing the sample; it lives beside the checkout.
from ugg.reference_data import DEXGRASPNET_SAMPLE, MISSING


@dataclass(frozen=True)
class SampleObject:
    """One object of the DexGraspNet sample: its grasps and its unit-scale surface samples."""

    code: str
    poses: np.ndarray
    scales: np.ndarray
    points: np.ndarray
    normals: np.ndarray


def union_surface_samples(mesh_path: Path, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points with outward normals, uniform over the surface of a union of convex parts.

    CoACD meshes are convex pieces that overlap; samples on a piece's faces that
    lie inside another piece are not on the object's surface (and their normals
    point into the object), so they are rejected.
    """
    import trimesh

    parts = trimesh.load(mesh_path, force="mesh", process=False).split(only_watertight=False)
    areas = np.array([part.area for part in parts])
    rng = np.random.default_rng(seed)
    points, normals, kept = [], [], 0
    while kept < count:
        for index, draws in enumerate(rng.multinomial(2 * (count - kept), areas / areas.sum())):
            if draws == 0:
                continue
            sample, face = trimesh.sample.sample_surface(parts[index], draws, seed=int(rng.integers(2**31)))
            outside_others = np.ones(len(sample), dtype=bool)
            for other_index, other in enumerate(parts):
                if other_index != index:
                    plane_distance = np.einsum(
                        "pfk,fk->pf", sample[:, None, :] - other.triangles[None, :, 0, :], other.face_normals
                    )
                    outside_others &= plane_distance.max(axis=1) > -1e-6
            points.append(sample[outside_others])
            normals.append(parts[index].face_normals[face][outside_others])
            kept += int(outside_others.sum())
    order = rng.permutation(kept)[:count]
    return np.concatenate(points)[order], np.concatenate(normals)[order]


@pytest.fixture(scope="session")
def dexgraspnet_sample() -> Path:
    """The DexGraspNet sample folder (``dataset/``, ``meshdata/``)."""
    if not (DEXGRASPNET_SAMPLE / "dataset").is_dir():
        pytest.skip(MISSING)
    return DEXGRASPNET_SAMPLE


@pytest.fixture(scope="session")
def dexgraspnet_objects(dexgraspnet_sample: Path) -> list[SampleObject]:
    """The sample's objects with their grasps and 2048 object surface samples each."""
    from ugg.hand.dexgraspnet import read_dexgraspnet_grasps

    objects = []
    for grasp_file in sorted((dexgraspnet_sample / "dataset").glob("*.npy")):
        code = grasp_file.stem
        poses, scales = read_dexgraspnet_grasps(grasp_file)
        points, normals = union_surface_samples(
            dexgraspnet_sample / "meshdata" / code / "coacd" / "decomposed.obj", 2048, seed=0
        )
        objects.append(SampleObject(code, poses, scales, points, normals))
    assert len(objects) == 2, "the sample holds two objects"
    return objects
