"""Hand geometry: collision primitives, seeded surface samples, contact candidates, display meshes.

The collision geometry is the hand's MJCF collision classes (``Hand.spec.parse``):
capsules, boxes and convex meshes (the ShadowHand's ``robot0:DC_Hand`` class:
capsules for the phalanges, boxes for the palm and the little-finger
metacarpal, 18 primitives on 17 of the 23 links; the LEAP Hand's boxes and its
convex fingertip meshes). Everything here is expressed in link frames; place it
in the world with ``forward_kinematics`` and ``points_in_world``. Every
function takes the hand first.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import torch

from ugg.errors import BadInput
from ugg.hand.kinematics import LinkFrames
from ugg.hand.registry import Hand
from ugg.hand.rotations import quaternion_to_matrix

if TYPE_CHECKING:
    import trimesh


class HandPoints(NamedTuple):
    """Points attached to the hand: ``points`` and unit outward ``normals`` (P, 3) in the
    frame of link ``link`` (P,), an index into ``hand.link_names``. numpy float64."""

    points: np.ndarray
    normals: np.ndarray
    link: np.ndarray


@dataclass(frozen=True)
class Primitives:
    """The collision primitives on one device/dtype, capsules first, then boxes, then convex meshes.

    ``link`` (G,) indexes ``hand.link_names``; ``rotation``/``translation`` (G, 3, 3)/(G, 3)
    place each primitive's frame in its link frame. Capsule g (``is_capsule[g]``) is
    the set of points within ``radius[g]`` of the segment z in [-h, h], h =
    ``half_length[g]``, of its frame; box g is |x_i| <= ``half_extent[g, i]``; convex
    mesh m (primitive ``n_capsules + n_boxes + m``) is n . x <= d for its face planes
    ``planes[m]`` (P, 4: n, d; padded by repeating a plane). The parameters of the
    other kinds are 0.
    """

    names: tuple[str, ...]
    link: torch.Tensor
    rotation: torch.Tensor
    translation: torch.Tensor
    is_capsule: torch.Tensor
    radius: torch.Tensor
    half_length: torch.Tensor
    half_extent: torch.Tensor
    is_mesh: torch.Tensor
    planes: torch.Tensor

    @property
    def n_capsules(self) -> int:
        return int(self.is_capsule.sum())

    @property
    def n_meshes(self) -> int:
        return int(self.planes.shape[0])

    @property
    def n_boxes(self) -> int:
        return len(self.names) - self.n_capsules - self.n_meshes


@functools.lru_cache(maxsize=16)
def primitives(hand: Hand, device: torch.device, dtype: torch.dtype) -> Primitives:
    """The hand's collision primitives cast to ``device``/``dtype`` (cached)."""
    primitives_of_kind = {
        kind: [p for p in hand.description.primitives if p.kind == kind] for kind in ("capsule", "box", "mesh")
    }
    ordered = primitives_of_kind["capsule"] + primitives_of_kind["box"] + primitives_of_kind["mesh"]
    is_capsule = np.array([p.kind == "capsule" for p in ordered])
    meshes = primitives_of_kind["mesh"]
    width = max((len(p.planes) for p in meshes), default=1)
    planes = np.zeros((len(meshes), width, 4))
    for index, mesh in enumerate(meshes):
        planes[index] = np.concatenate([mesh.planes, np.repeat(mesh.planes[:1], width - len(mesh.planes), axis=0)])

    def tensor(values, dtype=dtype) -> torch.Tensor:
        return torch.as_tensor(np.asarray(values), device=device, dtype=dtype)

    return Primitives(
        names=tuple(p.name for p in ordered),
        link=tensor([p.link for p in ordered], dtype=torch.long),
        rotation=tensor(quaternion_to_matrix(np.stack([p.quat for p in ordered]))),
        translation=tensor(np.stack([p.pos for p in ordered])),
        is_capsule=tensor(is_capsule, dtype=torch.bool),
        radius=tensor([p.size[0] if p.kind == "capsule" else 0.0 for p in ordered]),
        half_length=tensor([p.size[1] if p.kind == "capsule" else 0.0 for p in ordered]),
        half_extent=tensor([p.size if p.kind == "box" else np.zeros(3) for p in ordered]),
        is_mesh=tensor([p.kind == "mesh" for p in ordered], dtype=torch.bool),
        planes=tensor(planes),
    )


def primitive_frames(frames: LinkFrames, prims: Primitives) -> LinkFrames:
    """Frames (B, G, ...) of the primitives for link frames (B, L, ...)."""
    link_rotation = frames.rotation[..., prims.link, :, :]
    link_translation = frames.translation[..., prims.link, :]
    return LinkFrames(
        link_rotation @ prims.rotation,
        (link_rotation @ prims.translation[..., None]).squeeze(-1) + link_translation,
    )


def points_in_world(frames: LinkFrames, hand_points: HandPoints) -> tuple[torch.Tensor, torch.Tensor]:
    """Hand points and normals placed by link frames (B, L, ...): two (B, P, 3) tensors."""
    like = frames.translation
    link = torch.tensor(hand_points.link, device=like.device)
    points = torch.tensor(hand_points.points, device=like.device, dtype=like.dtype)
    normals = torch.tensor(hand_points.normals, device=like.device, dtype=like.dtype)
    rotation = frames.rotation[..., link, :, :]
    return (
        (rotation @ points[..., None]).squeeze(-1) + frames.translation[..., link, :],
        (rotation @ normals[..., None]).squeeze(-1),
    )


# --------------------------------------------------------------------------- sampling


def _sample_capsule(rng: np.random.Generator, count: int, radius: float, half: float):
    """Uniform samples on a capsule's surface (its own frame): cylinder and caps by area."""
    cylinder_area, caps_area = 4 * np.pi * radius * half, 4 * np.pi * radius**2
    on_cylinder = rng.random(count) < cylinder_area / (cylinder_area + caps_area)
    azimuth = rng.uniform(0, 2 * np.pi, count)
    # On a sphere, the height of a uniform point is uniform (Archimedes).
    height = rng.uniform(-1, 1, count)
    ring = np.sqrt(1 - height**2)
    normals = np.where(
        on_cylinder[:, None],
        np.stack([np.cos(azimuth), np.sin(azimuth), np.zeros(count)], -1),
        np.stack([ring * np.cos(azimuth), ring * np.sin(azimuth), height], -1),
    )
    centre_z = np.where(on_cylinder, rng.uniform(-half, half, count), np.sign(height) * half)
    points = radius * normals
    points[:, 2] += centre_z
    return points, normals


def _sample_box(rng: np.random.Generator, count: int, half: np.ndarray):
    """Uniform samples on a box's surface (its own frame): a face by area, then a point on it."""
    face_area = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]])
    axis = rng.choice(3, size=count, p=face_area / face_area.sum())
    side = rng.choice([-1.0, 1.0], size=count)
    points = rng.uniform(-1, 1, (count, 3)) * half
    points[np.arange(count), axis] = side * half[axis]
    normals = np.zeros((count, 3))
    normals[np.arange(count), axis] = side
    return points, normals


def _sample_mesh(rng: np.random.Generator, count: int, primitive, faces: np.ndarray | None = None):
    """Uniform samples on a convex mesh's hull (its own frame): a triangle by area, then a point on it."""
    faces = primitive.faces if faces is None else faces
    triangles = primitive.vertices[faces]
    normal = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    area = np.linalg.norm(normal, axis=1)
    chosen = rng.choice(len(faces), size=count, p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    corner = triangles[chosen]
    points = corner[:, 0] + u[:, None] * (corner[:, 1] - corner[:, 0]) + v[:, None] * (corner[:, 2] - corner[:, 0])
    unit = normal[chosen] / area[chosen, None]
    # Hull triangles are wound either way: orient each normal away from the hull's centroid.
    outward = np.sign(((corner[:, 0] - primitive.vertices.mean(axis=0)) * unit).sum(-1))[:, None]
    return points, unit * outward


def _signed_distance_numpy(points: np.ndarray, primitive) -> np.ndarray:
    """Inside-positive distance from points (link frame) to one primitive, for sample filtering
    (for a convex mesh: minus the largest plane excess, exact inside, a lower bound on the gap outside)."""
    rotation = quaternion_to_matrix(primitive.quat)
    local = (points - primitive.pos) @ rotation
    if primitive.kind == "mesh":
        return -(local @ primitive.planes[:, :3].T - primitive.planes[:, 3]).max(axis=1)
    if primitive.kind == "capsule":
        radius, half = primitive.size
        local[:, 2] -= np.clip(local[:, 2], -half, half)
        return radius - np.linalg.norm(local, axis=1)
    excess = np.abs(local) - primitive.size
    return -(np.linalg.norm(np.maximum(excess, 0), axis=1) + np.minimum(excess.max(axis=1), 0))


def _sample_primitive(rng, count, primitive):
    if primitive.kind == "capsule":
        points, normals = _sample_capsule(rng, count, *primitive.size)
    elif primitive.kind == "mesh":
        points, normals = _sample_mesh(rng, count, primitive)
    else:
        points, normals = _sample_box(rng, count, primitive.size)
    rotation = quaternion_to_matrix(primitive.quat)
    return points @ rotation.T + primitive.pos, normals @ rotation.T


def _mesh_area(primitive, faces: np.ndarray | None = None) -> float:
    triangles = primitive.vertices[primitive.faces if faces is None else faces]
    return float(np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=1).sum() / 2)


def _area(primitive) -> float:
    if primitive.kind == "mesh":
        return _mesh_area(primitive)
    if primitive.kind == "capsule":
        radius, half = primitive.size
        return 4 * np.pi * radius * half + 4 * np.pi * radius**2
    x, y, z = primitive.size
    return 8 * (x * y + y * z + x * z)


@functools.lru_cache(maxsize=32)
def surface_points(hand: Hand, count: int = 1024, seed: int = 0) -> HandPoints:
    """``count`` points uniform over the hand's collision surface, in link frames, sorted by link.

    Each link's surface is the boundary of the union of its primitives: samples
    that fall inside (or on) another primitive of the same link are rejected and
    drawn again, so the palm's two boxes contribute no points on their shared face.
    Deterministic for a given (count, seed). The arrays are read-only (cached).
    """
    rng = np.random.default_rng(seed)
    prims = hand.description.primitives
    area = np.array([_area(p) for p in prims])
    kept_points, kept_normals, kept_links, kept = [], [], [], 0
    while kept < count:
        per_primitive = rng.multinomial(count - kept, area / area.sum())
        for index, primitive in enumerate(prims):
            if per_primitive[index] == 0:
                continue
            points, normals = _sample_primitive(rng, per_primitive[index], primitive)
            on_surface = np.ones(len(points), dtype=bool)
            for other_index, other in enumerate(prims):
                if other_index != index and other.link == primitive.link:
                    on_surface &= _signed_distance_numpy(points, other) < -1e-9
            kept_points.append(points[on_surface])
            kept_normals.append(normals[on_surface])
            kept_links.append(np.full(on_surface.sum(), primitive.link))
            kept += int(on_surface.sum())
    link = np.concatenate(kept_links)[:count]
    order = np.argsort(link, kind="stable")
    result = HandPoints(
        np.concatenate(kept_points)[:count][order], np.concatenate(kept_normals)[:count][order], link[order]
    )
    for array in result:
        array.setflags(write=False)
    return result


def _palmar_faces(primitive, palmar: np.ndarray, half_angle: float) -> list:
    """The flat surfaces of a box or convex mesh (primitive frame) whose outward normal lies within
    ``half_angle`` of ``palmar`` (primitive frame): box faces as (axis, side), mesh triangles as indices."""
    cos_limit = np.cos(half_angle)
    if primitive.kind == "box":
        return [(axis, side) for axis in range(3) for side in (-1.0, 1.0) if side * palmar[axis] >= cos_limit]
    triangles = primitive.vertices[primitive.faces]
    normal = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    normal *= np.sign(((triangles[:, 0] - primitive.vertices.mean(axis=0)) * normal).sum(-1))[:, None]
    return list(np.flatnonzero(normal @ palmar >= cos_limit))


def _flat_candidates(rng, per_link: int, link: int, prims, palmar_link: np.ndarray, half_angle: float):
    """``per_link`` points on the palmar-facing faces of a link's boxes and convex meshes, uniform by
    area, none inside another primitive of the link; in the link frame, with outward normals."""
    surfaces = []  # (primitive, faces, area)
    for primitive in prims:
        if primitive.link != link or primitive.kind == "capsule":
            continue
        rotation = quaternion_to_matrix(primitive.quat)
        faces = _palmar_faces(primitive, rotation.T @ palmar_link, half_angle)
        if not faces:
            continue
        if primitive.kind == "box":
            half = primitive.size
            area = sum(4 * np.prod(np.delete(half, axis)) for axis, _ in faces)
        else:
            area = _mesh_area(primitive, primitive.faces[faces])
        surfaces.append((primitive, faces, area))
    if not surfaces:
        return None
    points, normals, kept = [], [], 0
    areas = np.array([area for _, _, area in surfaces])
    for _attempt in range(1000):
        if kept >= per_link:
            break
        for (primitive, faces, _), draws in zip(surfaces, rng.multinomial(per_link - kept, areas / areas.sum())):
            if draws == 0:
                continue
            if primitive.kind == "box":
                face_area = np.array([np.prod(np.delete(primitive.size, axis)) for axis, _ in faces])
                which = rng.choice(len(faces), size=draws, p=face_area / face_area.sum())
                local = rng.uniform(-1, 1, (draws, 3)) * primitive.size
                normal = np.zeros((draws, 3))
                for row, face in enumerate(which):
                    axis, side = faces[face]
                    local[row, axis] = side * primitive.size[axis]
                    normal[row, axis] = side
            else:
                local, normal = _sample_mesh(rng, draws, primitive, primitive.faces[faces])
            rotation = quaternion_to_matrix(primitive.quat)
            point, normal = local @ rotation.T + primitive.pos, normal @ rotation.T
            on_surface = np.ones(len(point), dtype=bool)
            for other in prims:
                if other is not primitive and other.link == link:
                    on_surface &= _signed_distance_numpy(point, other) < -1e-9
            points.append(point[on_surface])
            normals.append(normal[on_surface])
            kept += int(on_surface.sum())
    if kept < per_link:
        raise BadInput(f"link {link}: could not place {per_link} contact candidates on its palmar faces")
    return np.concatenate(points)[:per_link], np.concatenate(normals)[:per_link]


@functools.lru_cache(maxsize=32)
def contact_candidates(hand: Hand, per_link: int = 10, seed: int = 0, half_angle: float = np.pi / 4) -> HandPoints:
    """DexGraspNet-style contact candidates: ``per_link`` points on the palmar side of each phalanx.

    The links are those of ``hand.spec.palmar_directions``. On a capsule the points
    lie on its cylindrical part, uniform in height and within ``half_angle`` (rad) of
    the palmar direction around the capsule axis (one set per capsule); on a link's
    boxes and convex meshes they lie on the faces whose outward normal is within
    ``half_angle`` of it, uniform by area (one set per link). In link frames with
    outward normals. Read-only arrays (cached).
    """
    rng = np.random.default_rng(seed)
    palmar_of = hand.spec.palmar_directions
    prims = hand.description.primitives
    points, normals, links = [], [], []
    flat_done: set[int] = set()
    for primitive in prims:
        name = hand.link_names[primitive.link]
        if name not in palmar_of:
            continue
        if primitive.kind != "capsule":
            if primitive.link in flat_done:
                continue
            flat_done.add(primitive.link)
            found = _flat_candidates(rng, per_link, primitive.link, prims, np.array(palmar_of[name]), half_angle)
            if found is not None:
                points.append(found[0])
                normals.append(found[1])
                links.append(np.full(per_link, primitive.link))
            continue
        radius, half = primitive.size
        rotation = quaternion_to_matrix(primitive.quat)
        palmar = rotation.T @ np.array(palmar_of[name])
        centre_azimuth = np.arctan2(palmar[1], palmar[0])
        azimuth = centre_azimuth + rng.uniform(-half_angle, half_angle, per_link)
        normal = np.stack([np.cos(azimuth), np.sin(azimuth), np.zeros(per_link)], -1)
        point = radius * normal
        point[:, 2] = rng.uniform(-half, half, per_link)
        points.append(point @ rotation.T + primitive.pos)
        normals.append(normal @ rotation.T)
        links.append(np.full(per_link, primitive.link))
    result = HandPoints(np.concatenate(points), np.concatenate(normals), np.concatenate(links))
    for array in result:
        array.setflags(write=False)
    return result


def _tip_offset(primitive) -> np.ndarray:
    """A fingertip on a tip link's primitive (primitive frame): a capsule's far cap end along +z;
    a mesh's or a box's point farthest from the link's origin."""
    if primitive.kind == "capsule":
        radius, half = primitive.size
        return np.array([0.0, 0.0, half + radius])
    rotation = quaternion_to_matrix(primitive.quat)
    if primitive.kind == "mesh":
        corners = primitive.vertices
    else:
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * primitive.size
    return corners[np.linalg.norm(corners @ rotation.T + primitive.pos, axis=1).argmax()]


def _centre(primitive) -> np.ndarray:
    """The centre of a primitive in its own frame (a mesh: the mean of its hull vertices)."""
    return primitive.vertices.mean(axis=0) if primitive.kind == "mesh" else np.zeros(3)


@functools.lru_cache(maxsize=16)
def keypoints(hand: Hand) -> HandPoints:
    """A fixed, small set of points that says where the hand's parts are: the palm frame's origin
    (the pose's translation), the centre of every collision primitive and every fingertip (per link
    of ``hand.spec.fingertip_links``: the far end of its capsules, or its mesh's farthest vertex
    from the link origin when it has a mesh), in link frames. The ShadowHand: 1 + 18 + 5.

    ``normals`` is the palmar direction of each point's link (``hand.spec.palmar_directions``, else
    ``palm_direction``): the side of the part that grasps, not a surface normal of the point.
    Order: the origin, the primitives as the MJCF lists them, the tips. Read-only arrays (cached).
    """
    spec = hand.spec
    points, directions, links = [np.zeros(3)], [spec.palm_direction], [0]
    prims = hand.description.primitives
    tips = []
    for tip_link in spec.fingertip_links:
        on_link = [p for p in prims if hand.link_names[p.link] == tip_link]
        chosen = [p for p in on_link if p.kind == "capsule"] or [p for p in on_link if p.kind == "mesh"] or on_link[:1]
        tips.extend(chosen)
    tip_order = {id(p): index for index, p in enumerate(tips)}
    tips = sorted(tips, key=lambda p: (prims.index(p), tip_order[id(p)]))
    for primitive, is_tip in [(p, False) for p in prims] + [(p, True) for p in tips]:
        name = hand.link_names[primitive.link]
        offset = _tip_offset(primitive) if is_tip else _centre(primitive)
        points.append(quaternion_to_matrix(primitive.quat) @ offset + primitive.pos)
        directions.append(spec.palmar_directions.get(name, spec.palm_direction))
        links.append(primitive.link)
    result = HandPoints(np.array(points), np.array(directions, dtype=np.float64), np.array(links))
    for array in result:
        array.setflags(write=False)
    return result


# --------------------------------------------------------------------------- display


def _primitive_mesh(primitive) -> trimesh.Trimesh:
    """A display mesh of one collision primitive in its link frame."""
    import trimesh

    if primitive.kind == "capsule":
        mesh = trimesh.creation.capsule(height=2 * primitive.size[1], radius=primitive.size[0], count=[12, 12])
    elif primitive.kind == "box":
        mesh = trimesh.creation.box(extents=2 * primitive.size)
    else:
        mesh = trimesh.Trimesh(primitive.vertices, primitive.faces, process=False)
    transform = np.eye(4)
    transform[:3, :3] = quaternion_to_matrix(primitive.quat)
    transform[:3, 3] = primitive.pos
    return mesh.apply_transform(transform)


@functools.lru_cache(maxsize=8)
def visual_meshes(hand: Hand) -> dict[str, trimesh.Trimesh]:
    """The display mesh of each link (link name -> trimesh in the link frame), loaded on first use:
    the MJCF's visual meshes, or the collision geometry for a hand that ships none (LEAP)."""
    import trimesh

    meshes: dict[str, list] = {}
    for visual in hand.description.visual_meshes:
        mesh = trimesh.load(visual.file, force="mesh")
        mesh.apply_scale(visual.scale)
        transform = np.eye(4)
        transform[:3, :3] = quaternion_to_matrix(visual.quat)
        transform[:3, 3] = visual.pos
        mesh.apply_transform(transform)
        meshes.setdefault(hand.link_names[visual.link], []).append(mesh)
    if not hand.description.visual_meshes:
        for primitive in hand.description.primitives:
            meshes.setdefault(hand.link_names[primitive.link], []).append(_primitive_mesh(primitive))
    return {name: trimesh.util.concatenate(parts) for name, parts in meshes.items()}


def visual_mesh(hand: Hand, frames: LinkFrames, index: int = 0) -> trimesh.Trimesh:
    """The whole hand's display mesh placed by hand ``index`` of link frames (B, L, ...)."""
    import trimesh

    rotation = frames.rotation[index].detach().cpu().double().numpy()
    translation = frames.translation[index].detach().cpu().double().numpy()
    placed = []
    for name, mesh in visual_meshes(hand).items():
        link = hand.link_names.index(name)
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = rotation[link], translation[link]
        placed.append(mesh.copy().apply_transform(transform))
    return trimesh.util.concatenate(placed)
