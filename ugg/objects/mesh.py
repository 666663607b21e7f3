"""Mesh preparation: read, check, repair and normalise an object mesh (DESIGN §3).

The normalised object frame: the mesh is centred on its bounding-box centre and
divided by ``NORMALISE_MARGIN`` × its largest vertex radius, so it fits in a
sphere of radius ``1 / NORMALISE_MARGIN``. A grasp lives in the *scaled* frame,
the normalised mesh times a scale from ``SCALES`` (metres).

trimesh is imported inside the functions that need it, so importing this
module stays cheap for workers that only handle prepared arrays (the CoACD
child process imports it through ``workers.decompose``).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ugg.conventions import N_POINTS, NORMALISE_MARGIN, OBJECT_ID_HEX
from ugg.errors import BadInput
from ugg.objects.sources import MeshSource

if TYPE_CHECKING:
    import trimesh

#: Prefix of the byte serialisation hashed into ``object_id``; bump the version
#: if the serialisation ever changes, since every cached artefact is keyed by it.
_OBJECT_ID_DOMAIN = b"ugg-normalised-mesh-v1\n"
_POINT_SEED_DOMAIN = "ugg-surface-points-v1"


class MeshError(BadInput):
    """A mesh that cannot become an object; the message names the file and why."""

    def __init__(self, path: str | os.PathLike[str], reason: str):
        self.path = os.fspath(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")

    def __reduce__(self):
        # Workers send errors across processes (Ray, multiprocessing); the
        # default exception pickling would call __init__ with one argument.
        return (type(self), (self.path, self.reason))


@dataclass(frozen=True)
class PrepareParams:
    """How a mesh is checked and repaired; recorded with every prepared object.

    ``max_faces`` is checked on the triangles as read, before any repair, so an
    oversized mesh is refused before costly work. ``min_volume`` is in
    normalised units (the unit-sphere frame, where a full ball is 4.19): a
    mesh below it is flat or degenerate. The repair flags apply to meshes that
    are not ``pre_normalised`` (those are kept exactly as their file has them).
    ``max_pre_normalised_radius`` refuses a source that claims to be
    normalised but is not: DexGraspNet's CoACD pieces bulge slightly past the
    1/1.03 sphere (0.985 observed), never far past 1.
    """

    max_faces: int = 200_000
    min_volume: float = 1e-6
    merge_vertices: bool = True
    remove_degenerate_faces: bool = True
    fix_winding: bool = True
    max_pre_normalised_radius: float = 1.1

    def to_json(self) -> str:
        """Canonical JSON (sorted keys), as recorded in catalogues and manifests."""
        return json.dumps(asdict(self), sort_keys=True)

    def digest(self) -> str:
        """First 12 hex of the sha256 of ``to_json()``."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:12]


@dataclass(frozen=True, eq=False)
class PreparedMesh:
    """A checked mesh in the normalised object frame.

    ``vertices`` (V, 3) float64 and ``faces`` (F, 3) int64 are read-only.
    ``volume`` is in normalised units: the enclosed volume when the mesh is a
    closed, consistently wound surface, otherwise the volume of its convex hull
    (an upper bound; after repair, a ``watertight`` mesh has a consistent
    winding, so the flag tells which was used). A closed mesh made of several
    overlapping bodies (pybullet's random_urdfs, a pre-decomposed source's
    pieces) counts the overlaps once per body.
    """

    object_id: str
    source: MeshSource
    vertices: np.ndarray
    faces: np.ndarray
    watertight: bool
    volume: float
    params: PrepareParams


class MeshStats(NamedTuple):
    """Size of an object at a scale: ``bbox`` (6,) = min xyz then max xyz in
    metres, ``volume`` in m³ (same enclosed-or-hull rule as ``PreparedMesh``)."""

    bbox: np.ndarray
    volume: float


def prepare_mesh(source: MeshSource, params: PrepareParams = PrepareParams()) -> PreparedMesh:
    """Read ``source.path`` and return it checked, repaired and normalised.

    A ``pre_normalised`` source must be an OBJ; its vertices are kept bit for
    bit as the file writes them and all its pieces are concatenated in file
    order (no repair, no re-centring or re-scaling). Any other source is
    repaired (per ``params``) and normalised. Raises ``MeshError`` for a file
    that is missing, empty, unreadable, has no triangles or more than
    ``params.max_faces``, has non-finite vertices, nothing left after repair,
    or a volume below ``params.min_volume``.
    """
    path = source.path
    if not os.path.isfile(path):
        raise MeshError(path, "file not found")
    if os.path.getsize(path) == 0:
        raise MeshError(path, "empty file")
    if source.pre_normalised:
        if Path(path).suffix.lower() != ".obj":
            raise MeshError(path, "a pre-normalised source must be an OBJ file, read exactly as written")
        vertices, faces = read_obj_exact(path)
    else:
        vertices, faces = _read_with_trimesh(path)
    _check_raw(path, vertices, faces, params)

    if source.pre_normalised:
        radius = float(_vertex_radii(vertices).max())
        if radius > params.max_pre_normalised_radius:
            raise MeshError(
                path,
                f"claims to be normalised but reaches radius {radius:.4g} "
                f"(limit {params.max_pre_normalised_radius})",
            )
    else:
        vertices, faces = _repair(vertices, faces, params)
        if len(faces) == 0:
            raise MeshError(path, "no faces left after repair (every face was degenerate or a duplicate)")
        vertices = _normalise(path, vertices)

    mesh = _trimesh(vertices, faces)
    volume = enclosed_volume(mesh)
    if not volume >= params.min_volume:
        raise MeshError(
            path,
            f"volume {volume:.3g} (normalised units) is below min_volume {params.min_volume:g}: a flat or degenerate mesh",
        )
    vertices = np.array(vertices, dtype=np.float64, order="C")
    faces = np.array(faces, dtype=np.int64, order="C")
    vertices.setflags(write=False)
    faces.setflags(write=False)
    return PreparedMesh(
        object_id=object_id_of(vertices, faces),
        source=source,
        vertices=vertices,
        faces=faces,
        watertight=bool(mesh.is_watertight),
        volume=volume,
        params=params,
    )


def object_id_of(vertices: np.ndarray, faces: np.ndarray) -> str:
    """``object_id``: the first ``OBJECT_ID_HEX`` hex of a sha256 over
    ``_OBJECT_ID_DOMAIN`` ‖ V, F as two little-endian uint64 ‖ vertices as
    little-endian float64, row-major ‖ faces as little-endian int64, row-major.

    Negative zeros are written as +0.0, so that the same geometry gives the
    same id whatever arithmetic produced it; the bytes do not depend on the
    machine's endianness or on numpy's memory layout.
    """
    vertices = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64) + 0.0, dtype="<f8")
    faces = np.ascontiguousarray(faces, dtype="<i8")
    digest = hashlib.sha256(_OBJECT_ID_DOMAIN)
    digest.update(np.array([len(vertices), len(faces)], dtype="<u8").tobytes())
    digest.update(vertices.tobytes())
    digest.update(faces.tobytes())
    return digest.hexdigest()[:OBJECT_ID_HEX]


def sample_surface_points(
    vertices: np.ndarray,
    faces: np.ndarray,
    scale: float,
    n: int = N_POINTS,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points drawn uniformly by area on the surface, in the scaled frame.

    Returns ``(points, normals)``, both (n, 3) float32: points in metres
    (normalised vertices × ``scale``) and the unit normal of the face each
    point lies on (outward where the mesh is closed and consistently wound).
    The draw uses only ``numpy.random.default_rng(seed)``, so the same inputs
    and seed give the same bytes on every run and machine; catalogues pass
    ``point_seed(object_id, scale)``.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    corners = vertices[faces]
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    double_area = np.sqrt(cross[:, 0] * cross[:, 0] + cross[:, 1] * cross[:, 1] + cross[:, 2] * cross[:, 2])
    cumulative = np.cumsum(double_area)
    if len(cumulative) == 0 or not cumulative[-1] > 0:
        raise BadInput("cannot sample points on a mesh with zero surface area")
    rng = np.random.default_rng(seed)
    uniform = rng.random((n, 3))
    # Zero-area faces occupy no interval of the cumulative areas, so they are
    # never chosen and every chosen face has a well-defined normal.
    chosen = np.minimum(np.searchsorted(cumulative, uniform[:, 0] * cumulative[-1], side="right"), len(faces) - 1)
    root = np.sqrt(uniform[:, 1])[:, None]
    along = uniform[:, 2][:, None]
    a, b, c = corners[chosen, 0], corners[chosen, 1], corners[chosen, 2]
    points = (1.0 - root) * a + root * (1.0 - along) * b + root * along * c
    normals = cross[chosen] / double_area[chosen][:, None]
    return (points * scale).astype(np.float32), normals.astype(np.float32)


def point_seed(object_id: str, scale: float, base_seed: int = 0) -> int:
    """A stable 63-bit seed for the point cloud of (object, scale, base seed),
    from a sha256 of their text forms (fits a signed int64 column)."""
    text = f"{_POINT_SEED_DOMAIN}:{object_id}:{float(scale)!r}:{int(base_seed)}"
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") >> 1


def mesh_stats(vertices: np.ndarray, faces: np.ndarray, scale: float) -> MeshStats:
    """Bounding box (metres) and volume (m³) of a normalised mesh at ``scale``."""
    vertices = np.asarray(vertices, dtype=np.float64)
    scaled = vertices * scale
    bbox = np.concatenate([scaled.min(axis=0), scaled.max(axis=0)])
    return MeshStats(bbox=bbox, volume=enclosed_volume(_trimesh(vertices, faces)) * scale**3)


def enclosed_volume(mesh: trimesh.Trimesh) -> float:
    """The volume a mesh encloses if it is a closed, consistently wound
    surface; otherwise the volume of its convex hull (0 for a flat one)."""
    if mesh.is_volume:
        return float(abs(mesh.volume))
    try:
        # A flat hull has zero volume, and trimesh divides by it for the
        # centre of mass while orienting the hull: that warning means "flat".
        with np.errstate(divide="ignore", invalid="ignore"):
            return float(mesh.convex_hull.volume)
    except Exception:  # qhull refuses coplanar or too few points: no volume
        return 0.0


def read_obj_exact(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float64 and triangles (F, 3) int64 of an OBJ, exactly as
    written: vertices in file order, parsed with Python's correctly rounded
    ``float``, none merged; polygons fanned into triangles; ``o``/``g`` groups
    concatenated (each group keeps its own vertices, so a group is a connected
    component of the index graph). Texture, normal and material lines are
    ignored. Raises ``MeshError`` on a malformed line or a bad index."""
    vertices: list[tuple[float, float, float]] = []
    triangles: list[tuple[int, int, int]] = []
    try:
        with open(path, encoding="utf-8") as lines:
            for number, line in enumerate(lines, start=1):
                fields = line.split()
                if not fields:
                    continue
                try:
                    if fields[0] == "v":
                        vertices.append((float(fields[1]), float(fields[2]), float(fields[3])))
                    elif fields[0] == "f":
                        corners = [_obj_index(token, len(vertices)) for token in fields[1:]]
                        if len(corners) < 3:
                            raise BadInput("a face needs at least 3 corners")
                        triangles.extend((corners[0], corners[i], corners[i + 1]) for i in range(1, len(corners) - 1))
                except (ValueError, IndexError) as error:
                    raise MeshError(path, f"line {number}: {error}") from error
    except UnicodeDecodeError as error:
        raise MeshError(path, f"not a text OBJ file ({error})") from error
    return (
        np.array(vertices, dtype=np.float64).reshape(-1, 3),
        np.array(triangles, dtype=np.int64).reshape(-1, 3),
    )


def _obj_index(token: str, vertex_count: int) -> int:
    """0-based vertex index of an OBJ face corner ``v``, ``v/vt``, ``v//vn``;
    negative indices count back from the last vertex read."""
    index = int(token.split("/")[0])
    resolved = vertex_count + index if index < 0 else index - 1
    if not 0 <= resolved < vertex_count:
        raise IndexError(f"face refers to vertex {index}, but only {vertex_count} are defined so far")
    return resolved


def _read_with_trimesh(path: str) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    try:
        # load_scene + to_mesh concatenates every geometry of a multi-part
        # file (a glTF scene, OBJ groups) with its node transform applied.
        mesh = trimesh.load_scene(path, process=False).to_mesh()
    except Exception as error:  # loaders raise anything from IndexError to struct.error
        raise MeshError(path, f"unreadable mesh file ({type(error).__name__}: {error})") from error
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _check_raw(path: str, vertices: np.ndarray, faces: np.ndarray, params: PrepareParams) -> None:
    if len(faces) == 0:
        raise MeshError(path, "no triangles could be read (corrupt file or not a mesh)")
    if len(faces) > params.max_faces:
        raise MeshError(path, f"{len(faces)} triangles, over the limit of {params.max_faces} (max_faces)")
    bad = int(np.count_nonzero(~np.isfinite(vertices).all(axis=1)))
    if bad:
        raise MeshError(path, f"{bad} vertices are not finite (NaN or infinity)")


def _repair(vertices: np.ndarray, faces: np.ndarray, params: PrepareParams) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    # A plain mesh without visuals, so vertices split only for texture seams
    # (common in OBJ files) merge by position and the surface can close.
    mesh = _trimesh(vertices, faces)
    if params.merge_vertices:
        mesh.merge_vertices()
    if params.remove_degenerate_faces:
        mesh.update_faces(mesh.nondegenerate_faces())
        mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if params.fix_winding and len(mesh.faces):
        # Consistent, outward winding makes the enclosed volume and the point
        # normals meaningful; multibody treats each component on its own.
        trimesh.repair.fix_normals(mesh, multibody=True)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _normalise(path: str, vertices: np.ndarray) -> np.ndarray:
    """Centre on the bounding-box centre, divide by NORMALISE_MARGIN × max radius."""
    centred = vertices - (vertices.min(axis=0) + vertices.max(axis=0)) / 2.0
    radius = float(_vertex_radii(centred).max())
    if not radius > 0.0:
        raise MeshError(path, "all vertices coincide")
    return centred / (NORMALISE_MARGIN * radius)


def _vertex_radii(vertices: np.ndarray) -> np.ndarray:
    # Written out rather than np.linalg.norm so the result does not depend on
    # how a BLAS or SIMD reduction orders the sum: object ids hash these values.
    return np.sqrt(vertices[:, 0] * vertices[:, 0] + vertices[:, 1] * vertices[:, 1] + vertices[:, 2] * vertices[:, 2])


def _trimesh(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    import trimesh

    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
