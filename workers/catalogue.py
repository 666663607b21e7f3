"""The object catalogue: the stage that writes it (mesh file → normalised mesh, convex parts, point
clouds) and the references a worker reads objects back through (:class:`ObjectRef`, :func:`load_instance`).

``PrepareObjectStage.process(source)`` prepares one mesh (DESIGN §3), stores the
normalised mesh under ``cache/meshes/`` and its convex parts under
``cache/coacd/`` (both content-addressed by ``object_id``), samples a seeded
point cloud per scale and returns the catalogue rows. A bad mesh raises
:class:`ugg.objects.mesh.MeshError` naming the file; the executor turns it into
an ``errors`` row and the run goes on.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa

from schemas import OBJECTS
from schemas.layout import COACD_CACHE, MESH_CACHE, OBJECTS_PART
from ugg.conventions import N_POINTS, SCALES, scale_key
from ugg.objects.sources import MeshSource
from workers.stages import Resources
from workers.storage import Root, parquet_bytes


@dataclass(frozen=True)
class CatalogueEntry:
    """One prepared object: its rows (one per scale) and how its parts were made."""

    object_id: str
    source: str
    name: str
    rows: list[dict]
    parts_count: int
    parts_method: str
    parts_cached: bool
    decompose_s: float


@dataclass
class PrepareObjectStage:
    """Prepare and decompose one mesh; one CPU per object (CoACD is single-threaded)."""

    root_uri: str
    scales: tuple[float, ...] = SCALES
    point_base_seed: int = 0
    prepare_params: object = None
    coacd_params: object = None
    name: str = "prepare-decompose"
    resources: Resources = field(default_factory=lambda: Resources(cpus=1.0))

    def __post_init__(self) -> None:
        from ugg.objects.mesh import PrepareParams
        from workers.decompose import CoacdParams

        if self.prepare_params is None:
            self.prepare_params = PrepareParams()
        if self.coacd_params is None:
            self.coacd_params = CoacdParams()

    def process(self, source: MeshSource) -> CatalogueEntry:
        from ugg.objects.mesh import mesh_stats, point_seed, prepare_mesh, sample_surface_points
        from workers.decompose import ConvexPartsCache, decompose

        root = Root.open(self.root_uri)
        prepared = prepare_mesh(source, self.prepare_params)
        mesh_ref = MESH_CACHE.format(object_id=prepared.object_id)
        if not root.exists(mesh_ref):
            root.write_bytes_atomic(mesh_ref, mesh_npz_bytes(prepared.vertices, prepared.faces))
        parts, cached = decompose(prepared, self.coacd_params, ConvexPartsCache(root))
        parts_ref = COACD_CACHE.format(object_id=prepared.object_id, params_digest=parts.params_digest)

        rows = []
        for scale in self.scales:
            seed = point_seed(prepared.object_id, scale, self.point_base_seed)
            points, normals = sample_surface_points(prepared.vertices, prepared.faces, scale, N_POINTS, seed)
            bbox, volume = mesh_stats(prepared.vertices, prepared.faces, scale)
            rows.append(
                {
                    "object_id": prepared.object_id,
                    "source": source.uri,
                    "name": source.name,
                    "scale": float(scale),
                    "points": points.astype(np.float32),
                    "normals": normals.astype(np.float32),
                    "point_seed": int(seed),
                    "mesh_ref": mesh_ref,
                    "parts_ref": parts_ref,
                    "parts_count": len(parts.parts),
                    "parts_method": parts.method,
                    "bbox": np.asarray(bbox, dtype=np.float32),
                    "volume_m3": float(volume),
                    "watertight": bool(prepared.watertight),
                    "prepare_params": prepared.params.to_json(),
                    "decompose_params": self.coacd_params.key_json(),
                }
            )
        return CatalogueEntry(
            object_id=prepared.object_id,
            source=source.uri,
            name=source.name,
            rows=rows,
            parts_count=len(parts.parts),
            parts_method=parts.method,
            parts_cached=cached,
            decompose_s=parts.elapsed_s,
        )


def mesh_npz_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, vertices=np.asarray(vertices, np.float64), faces=np.asarray(faces, np.int64))
    return buffer.getvalue()


def load_mesh_npz(root: Root, mesh_ref: str) -> tuple[np.ndarray, np.ndarray]:
    """The normalised (unscaled) mesh of a catalogue row."""
    with np.load(io.BytesIO(root.read_bytes(mesh_ref)), allow_pickle=False) as data:
        return data["vertices"], data["faces"]


def rows_to_table(rows: list[dict]) -> pa.Table:
    """Catalogue rows → an ``objects`` table with the schema's exact types."""
    columns = {}
    for field_ in OBJECTS:
        values = [row[field_.name] for row in rows]
        if field_.name in ("points", "normals"):
            flat = np.concatenate([np.asarray(v, np.float32).reshape(-1) for v in values]) if values else np.zeros(0, np.float32)
            inner = pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), 3)
            columns[field_.name] = pa.FixedSizeListArray.from_arrays(inner, N_POINTS)
        elif field_.name == "bbox":
            flat = np.concatenate([np.asarray(v, np.float32) for v in values]) if values else np.zeros(0, np.float32)
            columns[field_.name] = pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), 6)
        else:
            columns[field_.name] = pa.array(values, field_.type)
    return pa.Table.from_pydict(columns, schema=OBJECTS)


def write_catalogue_part(root: Root, rows: list[dict]) -> str:
    """Write rows as a new catalogue part named by its content digest; returns its path."""
    import hashlib

    data = parquet_bytes(rows_to_table(rows))
    path = OBJECTS_PART.format(digest=hashlib.sha256(data).hexdigest()[:16])
    root.write_bytes_atomic(path, data)
    return path


@dataclass(frozen=True)
class ObjectRef:
    """What a worker needs to rebuild one catalogued (object, scale) from ROOT."""

    object_id: str
    name: str
    scale: float
    points: np.ndarray
    normals: np.ndarray
    mesh_ref: str
    parts_ref: str

    @property
    def key(self) -> tuple[str, float]:
        return (self.object_id, scale_key(self.scale))


def object_refs(catalogue: pa.Table) -> list[ObjectRef]:
    """The references of catalogue rows (``Dataset.catalogue``); decodes only these rows' points."""
    from workers.dataset import batch_points

    points, normals = batch_points(catalogue, "points"), batch_points(catalogue, "normals")
    plain = catalogue.select(["object_id", "name", "scale", "mesh_ref", "parts_ref"]).to_pylist()
    return [
        ObjectRef(row["object_id"], row["name"], scale_key(row["scale"]), points[i], normals[i], row["mesh_ref"], row["parts_ref"])
        for i, row in enumerate(plain)
    ]


def _scaled_mesh(root: Root, ref: ObjectRef) -> tuple[np.ndarray, np.ndarray]:
    vertices, faces = load_mesh_npz(root, ref.mesh_ref)
    return vertices * ref.scale, faces


def load_surface(root_uri: str, ref: ObjectRef) -> tuple[np.ndarray, np.ndarray]:
    """The mesh of a catalogue reference at its scale, (vertices (V, 3) metres, faces (F, 3)), without
    its convex parts: what sampling needs (TTA's surface), not simulation."""
    return _scaled_mesh(Root.open(root_uri), ref)


def load_instance(root_uri: str, ref: ObjectRef):
    """The simulation-ready ``ObjectInstance`` of a catalogue reference (mesh and convex parts from ROOT)."""
    from ugg.objects.instance import ObjectInstance
    from workers.decompose import load_parts

    root = Root.open(root_uri)
    vertices, faces = _scaled_mesh(root, ref)
    parts = load_parts(root, ref.parts_ref)
    return ObjectInstance(
        object_id=ref.object_id,
        name=ref.name,
        scale=ref.scale,
        vertices=vertices,
        faces=faces,
        parts=tuple((v * ref.scale, f) for v, f in parts),
        points=ref.points,
        normals=ref.normals,
    )


@dataclass
class InstanceCache:
    """The last object loaded: a shard's items are sorted by object, so one is enough."""

    key: tuple | None = None
    instance: object = None

    def get(self, root_uri: str, ref: ObjectRef):
        key = (root_uri, *ref.key)
        if key != self.key:
            self.key, self.instance = key, load_instance(root_uri, ref)
        return self.instance
