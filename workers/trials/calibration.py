"""Trial inputs for calibrating the backends: objects from convex parts, and the DexGraspNet sample.

The DexGraspNet sample (``<shared>/data/dexgraspnet-sample``, see its README)
holds two objects as convex pieces of the unit-sphere-normalised mesh and the
grasps its authors validated in Isaac Gym. Each grasp's object is the mesh
times the grasp's ``scale``, so the sample becomes one :class:`ObjectInstance`
per (object, scale) with the poses recorded at that scale. The data is read
where it lies and never copied into the repository (CC BY-NC 4.0).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ugg.conventions import N_POINTS, OBJECT_ID_HEX
from ugg.objects.instance import ObjectInstance
from ugg.reference_data import DEXGRASPNET_SAMPLE

#: A surface sample of a part counts as inside another part this far below that part's faces (m).
_INSIDE_TOLERANCE = 1e-6


@dataclass(frozen=True)
class CalibrationSet:
    """One object at one scale and the grasp poses (n, 31) recorded for it."""

    obj: ObjectInstance
    poses: np.ndarray


def instance_from_parts(
    name: str, parts: list[tuple[np.ndarray, np.ndarray]], scale: float = 1.0, seed: int = 0
) -> ObjectInstance:
    """An :class:`ObjectInstance` whose mesh is the union of convex ``parts`` (vertices, faces) times ``scale``.

    The frame is kept as given (the parts are assumed normalised already). The
    ``N_POINTS`` surface samples are drawn, area-weighted and seeded, from the
    parts' faces, leaving out those that lie inside another part (where pieces
    meet), with each face's outward normal.
    """
    import trimesh

    scaled = [(np.asarray(v, np.float64) * scale, np.asarray(f, np.int64)) for v, f in parts]
    meshes = [trimesh.Trimesh(v, f, process=False) for v, f in scaled]
    rng = np.random.default_rng(seed)
    points, normals = _exterior_samples(meshes, N_POINTS, rng)
    offsets = np.cumsum([0] + [len(v) for v, _ in scaled])[:-1]
    vertices = np.concatenate([v for v, _ in scaled])
    faces = np.concatenate([f + o for (_, f), o in zip(scaled, offsets)])
    digest = hashlib.sha256(np.ascontiguousarray(vertices / scale, np.float64).tobytes()).hexdigest()
    return ObjectInstance(
        object_id=digest[:OBJECT_ID_HEX],
        name=name,
        scale=float(scale),
        vertices=vertices,
        faces=faces,
        parts=tuple(scaled),
        points=points,
        normals=normals,
    )


def _exterior_samples(meshes, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    areas = [m.area_faces for m in meshes]
    face_part = np.concatenate([np.full(len(a), i) for i, a in enumerate(areas)])
    face_index = np.concatenate([np.arange(len(a)) for a in areas])
    weights = np.concatenate(list(areas))
    weights = weights / weights.sum()
    points, normals = [], []
    while sum(len(p) for p in points) < count:
        chosen = rng.choice(len(weights), size=2 * count, p=weights)
        u, v = rng.random((2, len(chosen)))
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        batch = np.empty((len(chosen), 3))
        batch_normals = np.empty((len(chosen), 3))
        for part, mesh in enumerate(meshes):
            here = face_part[chosen] == part
            triangles = mesh.triangles[face_index[chosen][here]]
            batch[here] = (
                triangles[:, 0]
                + u[here, None] * (triangles[:, 1] - triangles[:, 0])
                + v[here, None] * (triangles[:, 2] - triangles[:, 0])
            )
            batch_normals[here] = mesh.face_normals[face_index[chosen][here]]
        inside_other = np.zeros(len(chosen), bool)
        for part, mesh in enumerate(meshes):
            others = face_part[chosen] != part
            # Inside a convex part: below every face plane.
            height = np.einsum("pfk,fk->pf", batch[others, None, :] - mesh.triangles[None, :, 0], mesh.face_normals)
            inside_other[np.flatnonzero(others)[(height < -_INSIDE_TOLERANCE).all(axis=1)]] = True
        points.append(batch[~inside_other])
        normals.append(batch_normals[~inside_other])
    return np.concatenate(points)[:count], np.concatenate(normals)[:count]


def pushed_off(poses: np.ndarray, seed: int, low_m: float = 0.01, high_m: float = 0.03) -> np.ndarray:
    """The poses (n, 31) with the palm moved ``low_m`` to ``high_m`` in a seeded random direction each:
    near misses of a validated grasp, mostly failures, for checking that backends agree on those too."""
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=(len(poses), 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    out = np.array(poses, np.float64, copy=True)
    out[:, :3] += direction * rng.uniform(low_m, high_m, size=(len(poses), 1))
    return out


def moved_back(poses: np.ndarray, distance_m: float, hand: str = "shadow") -> np.ndarray:
    """The poses (n, hand.pose_dim) with the palm moved ``distance_m`` out of the back of the hand (against
    its palm direction, ``Hand.spec.palm_direction``: +y of the ShadowHand's palm frame, +z of the LEAP
    Hand's), away from the grasp: at 10 cm no finger reaches the object, a negative control."""
    from ugg.conventions import POSE_ROT6D, POSE_TRANSLATION
    from ugg.hand.registry import get_hand
    from ugg.hand.rotations import rot6d_to_matrix

    out = np.array(poses, dtype=np.float64, copy=True)
    back = -np.asarray(get_hand(hand).spec.palm_direction, dtype=np.float64)
    out[:, POSE_TRANSLATION] += distance_m * (rot6d_to_matrix(out[:, POSE_ROT6D]) @ back)
    return out


def read_convex_parts_obj(path: str | Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """The convex pieces of an OBJ with one ``o`` group per piece (CoACD's ``decomposed.obj``)."""
    parts: list[tuple[list, list]] = []
    vertices: list[list[float]] = []
    for line in Path(path).read_text().splitlines():
        fields = line.split()
        if not fields:
            continue
        if fields[0] == "o":
            parts.append(([], []))
        elif fields[0] == "v":
            vertices.append([float(x) for x in fields[1:4]])
            parts[-1][0].append(len(vertices) - 1)
        elif fields[0] == "f":
            parts[-1][1].append([int(x.split("/")[0]) - 1 for x in fields[1:4]])
    vertices_array = np.array(vertices, np.float64)
    out = []
    for vertex_ids, faces in parts:
        remap = {g: i for i, g in enumerate(vertex_ids)}
        out.append((vertices_array[vertex_ids], np.array([[remap[g] for g in f] for f in faces], np.int64)))
    return out


def load_dexgraspnet_sample(root: str | Path = DEXGRASPNET_SAMPLE) -> list[CalibrationSet]:
    """One :class:`CalibrationSet` per (object, scale) of the sample, sorted by object code then scale.

    Raises ``FileNotFoundError`` naming ``root`` when the sample is absent.
    """
    from ugg.hand.dexgraspnet import read_dexgraspnet_grasps

    root = Path(root)
    grasp_files = sorted((root / "dataset").glob("*.npy"))
    if not grasp_files:
        raise FileNotFoundError(f"no DexGraspNet sample under {root} (expected dataset/<code>.npy)")
    sets = []
    for grasp_file in grasp_files:
        code = grasp_file.stem
        parts = read_convex_parts_obj(root / "meshdata" / code / "coacd" / "decomposed.obj")
        poses, scales = read_dexgraspnet_grasps(grasp_file)
        for scale in np.unique(np.round(scales, 6)):
            chosen = np.isclose(scales, scale, atol=1e-6)
            sets.append(CalibrationSet(instance_from_parts(code, parts, float(scale)), poses[chosen]))
    return sets
