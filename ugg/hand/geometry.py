"""Hand geometry: collision primitives, seeded surface samples, contact candidates, display meshes.

The collision geometry is the MJCF's ``robot0:DC_Hand`` class: capsules for the
phalanges, boxes for the palm and the little-finger metacarpal, 18 primitives on
17 of the 23 links (knuckles and the thumb base/hub carry none). Everything here
is expressed in link frames; place it in the world with ``forward_kinematics``
and ``points_in_world``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import torch

from ugg.hand.description import LINK_NAMES, hand_description
from ugg.hand.kinematics import LinkFrames
from ugg.hand.rotations import quaternion_to_matrix

if TYPE_CHECKING:
    import trimesh

#: Outward direction, in the link frame, of the palmar side of each phalanx: the
#: side a finger flexes towards (fingers flex about +x, turning +z towards -y;
#: the thumb's two distal joints turn about +y with negative angles, towards -x).
#: DexGraspNet's ShadowHand contact candidates lie on these sides.
PALMAR_DIRECTION: dict[str, tuple[float, float, float]] = {
    **{
        f"robot0:{finger}{phalanx}": (0.0, -1.0, 0.0)
        for finger in ("ff", "mf", "rf", "lf")
        for phalanx in ("proximal", "middle", "distal")
    },
    **{f"robot0:th{phalanx}": (-1.0, 0.0, 0.0) for phalanx in ("proximal", "middle", "distal")},
}


#: Palmar direction of the palm's boxes and the little-finger metacarpal (palm frame): the side
#: the fingers close towards.
PALM_DIRECTION: tuple[float, float, float] = (0.0, -1.0, 0.0)


class HandPoints(NamedTuple):
    """Points attached to the hand: ``points`` and unit outward ``normals`` (P, 3) in the
    frame of link ``link`` (P,), an index into ``LINK_NAMES``. numpy float64."""

    points: np.ndarray
    normals: np.ndarray
    link: np.ndarray


@dataclass(frozen=True)
class Primitives:
    """The collision primitives on one device/dtype, capsules first, then boxes.

    ``link`` (G,) indexes ``LINK_NAMES``; ``rotation``/``translation`` (G, 3, 3)/(G, 3)
    place each primitive's frame in its link frame. Capsule g (``is_capsule[g]``) is
    the set of points within ``radius[g]`` of the segment z in [-h, h], h =
    ``half_length[g]``, of its frame; box g is |x_i| <= ``half_extent[g, i]``. The
    parameters of the other kind are 0.
    """

    names: tuple[str, ...]
    link: torch.Tensor
    rotation: torch.Tensor
    translation: torch.Tensor
    is_capsule: torch.Tensor
    radius: torch.Tensor
    half_length: torch.Tensor
    half_extent: torch.Tensor

    @property
    def n_capsules(self) -> int:
        return int(self.is_capsule.sum())


@functools.lru_cache(maxsize=8)
def primitives(device: torch.device, dtype: torch.dtype) -> Primitives:
    """The collision primitives cast to ``device``/``dtype`` (cached)."""
    primitives_of_kind = {kind: [p for p in hand_description().primitives if p.kind == kind] for kind in ("capsule", "box")}
    ordered = primitives_of_kind["capsule"] + primitives_of_kind["box"]
    is_capsule = np.array([p.kind == "capsule" for p in ordered])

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


def _signed_distance_numpy(points: np.ndarray, primitive) -> np.ndarray:
    """Inside-positive distance from points (link frame) to one primitive, for sample filtering."""
    rotation = quaternion_to_matrix(primitive.quat)
    local = (points - primitive.pos) @ rotation
    if primitive.kind == "capsule":
        radius, half = primitive.size
        local[:, 2] -= np.clip(local[:, 2], -half, half)
        return radius - np.linalg.norm(local, axis=1)
    excess = np.abs(local) - primitive.size
    return -(np.linalg.norm(np.maximum(excess, 0), axis=1) + np.minimum(excess.max(axis=1), 0))


def _sample_primitive(rng, count, primitive):
    if primitive.kind == "capsule":
        points, normals = _sample_capsule(rng, count, *primitive.size)
    else:
        points, normals = _sample_box(rng, count, primitive.size)
    rotation = quaternion_to_matrix(primitive.quat)
    return points @ rotation.T + primitive.pos, normals @ rotation.T


def _area(primitive) -> float:
    if primitive.kind == "capsule":
        radius, half = primitive.size
        return 4 * np.pi * radius * half + 4 * np.pi * radius**2
    x, y, z = primitive.size
    return 8 * (x * y + y * z + x * z)


@functools.lru_cache(maxsize=16)
def surface_points(count: int = 1024, seed: int = 0) -> HandPoints:
    """``count`` points uniform over the hand's collision surface, in link frames, sorted by link.

    Each link's surface is the boundary of the union of its primitives: samples
    that fall inside (or on) another primitive of the same link are rejected and
    drawn again, so the palm's two boxes contribute no points on their shared face.
    Deterministic for a given (count, seed). The arrays are read-only (cached).
    """
    rng = np.random.default_rng(seed)
    prims = hand_description().primitives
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


@functools.lru_cache(maxsize=16)
def contact_candidates(per_link: int = 10, seed: int = 0, half_angle: float = np.pi / 4) -> HandPoints:
    """DexGraspNet-style contact candidates: ``per_link`` points on the palmar side of each phalanx.

    Points lie on the cylindrical part of the link's capsule, uniform in height
    and within ``half_angle`` (rad) of ``PALMAR_DIRECTION`` around the capsule
    axis, in link frames with outward normals. Read-only arrays (cached).
    """
    rng = np.random.default_rng(seed)
    points, normals, links = [], [], []
    for primitive in hand_description().primitives:
        name = LINK_NAMES[primitive.link]
        if primitive.kind != "capsule" or name not in PALMAR_DIRECTION:
            continue
        radius, half = primitive.size
        rotation = quaternion_to_matrix(primitive.quat)
        palmar = rotation.T @ np.array(PALMAR_DIRECTION[name])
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


@functools.cache
def keypoints() -> HandPoints:
    """A fixed, small set of points that says where the hand's parts are: the palm frame's origin
    (the pose's translation), the centre of every collision primitive (the palm's two boxes, the
    little-finger metacarpal, the 15 phalanges: 18) and every fingertip (the far end of each distal
    capsule: 5), in link frames.

    ``normals`` is the palmar direction of each point's link (``PALMAR_DIRECTION``, the palm's
    ``PALM_DIRECTION``): the side of the part that grasps, not a surface normal of the point.
    Order: the origin, the primitives as the MJCF lists them, the tips. Read-only arrays (cached).
    """
    points, directions, links = [np.zeros(3)], [PALM_DIRECTION], [0]
    prims = hand_description().primitives
    tips = [p for p in prims if p.kind == "capsule" and LINK_NAMES[p.link].endswith("distal")]
    for primitive, is_tip in [(p, False) for p in prims] + [(p, True) for p in tips]:
        name = LINK_NAMES[primitive.link]
        offset = np.zeros(3)
        if is_tip:
            radius, half = primitive.size
            offset[2] = half + radius
        points.append(quaternion_to_matrix(primitive.quat) @ offset + primitive.pos)
        directions.append(PALMAR_DIRECTION.get(name, PALM_DIRECTION))
        links.append(primitive.link)
    result = HandPoints(np.array(points), np.array(directions, dtype=np.float64), np.array(links))
    for array in result:
        array.setflags(write=False)
    return result


# --------------------------------------------------------------------------- display


@functools.cache
def visual_meshes() -> dict[str, trimesh.Trimesh]:
    """The display mesh of each link (link name -> trimesh in the link frame), loaded on first use."""
    import trimesh

    meshes: dict[str, list] = {}
    for visual in hand_description().visual_meshes:
        mesh = trimesh.load(visual.file, force="mesh")
        mesh.apply_scale(visual.scale)
        transform = np.eye(4)
        transform[:3, :3] = quaternion_to_matrix(visual.quat)
        transform[:3, 3] = visual.pos
        mesh.apply_transform(transform)
        meshes.setdefault(LINK_NAMES[visual.link], []).append(mesh)
    return {name: trimesh.util.concatenate(parts) for name, parts in meshes.items()}


def visual_mesh(frames: LinkFrames, index: int = 0) -> trimesh.Trimesh:
    """The whole hand's display mesh placed by hand ``index`` of link frames (B, L, ...)."""
    import trimesh

    rotation = frames.rotation[index].detach().cpu().double().numpy()
    translation = frames.translation[index].detach().cpu().double().numpy()
    placed = []
    for name, mesh in visual_meshes().items():
        link = LINK_NAMES.index(name)
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = rotation[link], translation[link]
        placed.append(mesh.copy().apply_transform(transform))
    return trimesh.util.concatenate(placed)
