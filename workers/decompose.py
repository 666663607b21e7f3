"""CoACD convex decomposition with a content-addressed cache, a time budget and
a fallback (DESIGN §1, §5).

The simulator needs an object as convex parts. CoACD computes them; it is slow
(seconds to minutes per mesh), can hang, and as C++ can crash the process, so
it runs in a child process that is killed when its budget runs out. Results
are stored under ``cache/coacd/<object_id>-<params_digest>.npz`` of the dataset
root and reused by every later run with the same mesh and parameters.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import io
import json
import logging
import multiprocessing
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ugg.errors import BadInput
from ugg.objects.mesh import MeshError, PreparedMesh

if TYPE_CHECKING:
    from workers.storage import Root

log = logging.getLogger(__name__)

METHODS = ("coacd", "convex_hull_fallback", "source")

#: Parts whose convex hull encloses less than this (normalised units, where the
#: object fits a sphere of radius 1/1.03) are slivers that physics engines
#: refuse to cook; they are dropped.
MIN_PART_VOLUME = 1e-9

_CACHE_FORMAT = "ugg-convex-parts-v1"


@dataclass(frozen=True)
class CoacdParams:
    """CoACD settings. ``threshold`` is DexGraspNet's concavity limit; the
    search settings (``preprocess_resolution`` … ``mcts_max_depth``) are
    cheaper than CoACD's defaults so that a typical object takes seconds, not
    minutes, on a 2-core CPU. ``max_convex_hull`` caps the part count (CoACD
    merges parts down to it), since simulation cost grows with it.
    ``timeout_s`` is the wall-clock budget of the child process, start-up
    included.
    """

    threshold: float = 0.08
    max_convex_hull: int = 32
    preprocess_mode: str = "auto"
    preprocess_resolution: int = 50
    resolution: int = 1000
    mcts_nodes: int = 10
    mcts_iterations: int = 60
    mcts_max_depth: int = 2
    merge: bool = True
    seed: int = 0
    timeout_s: float = 120.0

    def coacd_kwargs(self) -> dict:
        """Keyword arguments of ``coacd.run_coacd``: every field but the budget."""
        fields = dataclasses.asdict(self)
        del fields["timeout_s"]
        return fields

    def to_json(self) -> str:
        """Every setting, the budget included, as canonical JSON (sorted keys)."""
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    def key_json(self) -> str:
        """The settings that shape the parts, as canonical JSON: the catalogue's key.

        The time budget is left out, as in ``digest``: a new budget must not
        add catalogue rows, a new threshold must."""
        return json.dumps(self.coacd_kwargs(), sort_keys=True)

    def digest(self) -> str:
        """First 12 hex of a sha256 over the settings that shape the parts and
        the installed CoACD version. The budget is left out: a decomposition
        that finishes is the same whatever budget it had, and a timed-out one
        is never cached (see ``decompose``)."""
        try:
            version = importlib.metadata.version("coacd")
        except importlib.metadata.PackageNotFoundError:
            version = "not installed"
        text = json.dumps({"coacd": version, **self.coacd_kwargs()}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]


@dataclass(frozen=True, eq=False)
class ConvexParts:
    """An object as convex parts, in the normalised object frame.

    ``parts`` holds (vertices (v, 3) float64, faces (f, 3) int64) per part,
    each the convex hull of its points with outward winding. ``method`` is one
    of ``METHODS``; ``reason`` says why CoACD's result was replaced by the
    convex hull of the whole mesh (None otherwise). ``elapsed_s`` is the wall
    time of the run that produced the parts, kept as it was when read back
    from the cache.
    """

    parts: tuple[tuple[np.ndarray, np.ndarray], ...]
    method: str
    params_digest: str
    elapsed_s: float
    reason: str | None = None


class ConvexPartsCache:
    """Convex parts stored under ``cache/coacd/`` of a dataset root.

    One ``.npz`` per (object_id, params digest), written atomically, holding
    plain arrays only (no pickle): all parts' vertices and faces concatenated
    with per-part offsets, and a JSON record of method, reason and time.
    """

    def __init__(self, root: Root):
        self.root = root

    def key(self, object_id: str, params_digest: str) -> str:
        """Root-relative path of an entry."""
        from schemas.layout import COACD_CACHE

        return COACD_CACHE.format(object_id=object_id, params_digest=params_digest)

    def get(self, object_id: str, params: CoacdParams) -> ConvexParts | None:
        """The cached parts, or None when absent or unreadable (a corrupt
        entry is logged and treated as a miss; the next ``put`` replaces it)."""
        digest = params.digest()
        key = self.key(object_id, digest)
        if not self.root.exists(key):
            return None
        try:
            return _parts_from_npz(self.root.read_bytes(key), object_id, digest)
        except Exception as error:  # zipfile, zlib and numpy raise many types on bad bytes
            log.warning("ignoring unreadable convex-parts cache entry %s: %s: %s", key, type(error).__name__, error)
            return None

    def put(self, object_id: str, parts: ConvexParts) -> str:
        """Store ``parts`` and return the entry's root-relative path."""
        key = self.key(object_id, parts.params_digest)
        self.root.write_bytes_atomic(key, _parts_to_npz(object_id, parts))
        return key


def load_parts(root: Root, parts_ref: str) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """The parts of a cache entry named by its root-relative path (a catalogue
    row's ``parts_ref``). Raises ``ValueError`` naming the entry if it is
    missing, unreadable or does not match its name."""
    object_id, _, digest = parts_ref.rsplit("/", 1)[-1].removesuffix(".npz").rpartition("-")
    if not root.exists(parts_ref):
        raise BadInput(f"convex parts {parts_ref!r} not found in {root.public_uri}")
    try:
        return _parts_from_npz(root.read_bytes(parts_ref), object_id, digest).parts
    except Exception as error:  # as in ConvexPartsCache.get, bad bytes raise many types
        raise BadInput(f"convex parts {parts_ref!r} unreadable: {type(error).__name__}: {error}") from error


def decompose(prepared: PreparedMesh, params: CoacdParams, cache: ConvexPartsCache) -> tuple[ConvexParts, bool]:
    """Convex parts of a prepared mesh, and whether they came from the cache.

    A pre-decomposed source is split into its pieces (the connected components
    of its index graph, in file order; method ``source``). Otherwise CoACD
    runs in a child process within ``params.timeout_s``; if it times out,
    crashes, raises or yields no usable part, the convex hull of the whole
    mesh stands in (method ``convex_hull_fallback``, with the reason). Every
    part is re-hulled with trimesh and slivers below ``MIN_PART_VOLUME`` are
    dropped. Results are cached under the settings' digest, except a timed-out
    run's fallback: a timeout says more about the machine and the budget than
    about the mesh, so a later run with more time tries again. The fallback is
    still stored, under its own name (``<digest>hull``), so the catalogue row
    that uses it points at parts that exist. Raises ``MeshError`` only if even
    the mesh's own convex hull is not a solid.
    """
    cached = cache.get(prepared.object_id, params)
    if cached is not None:
        return cached, True
    started = time.monotonic()
    reason = None
    timed_out = False
    if prepared.source.pre_decomposed:
        method = "source"
        parts = _convex_hulls(_connected_pieces(prepared.vertices, prepared.faces))
        if not parts:
            reason = "every source piece is degenerate"
    else:
        method = "coacd"
        raw_parts, reason, timed_out = _run_coacd_in_child(prepared.vertices, prepared.faces, params)
        parts = _convex_hulls(raw_parts)
        if reason is None and not parts:
            reason = f"CoACD returned {len(raw_parts)} parts, none of them a solid convex hull"
    if reason is not None:
        method = "convex_hull_fallback"
        parts = _convex_hulls([(prepared.vertices, prepared.faces)])
        if not parts:
            raise MeshError(prepared.source.path, f"{reason}, and the mesh's own convex hull is not solid either")
    result = ConvexParts(
        parts=tuple(parts),
        method=method,
        # Not hex, so the name never collides with a real digest and `cache.get` misses it next time.
        params_digest=params.digest() + ("hull" if timed_out else ""),
        elapsed_s=time.monotonic() - started,
        reason=reason,
    )
    cache.put(prepared.object_id, result)
    return result, False


def _run_coacd_in_child(
    vertices: np.ndarray, faces: np.ndarray, params: CoacdParams
) -> tuple[list[tuple[np.ndarray, np.ndarray]], str | None, bool]:
    """Run CoACD in a spawned process; returns (parts, failure reason, timed out).

    'spawn' rather than 'fork': the caller may hold threads (Ray, pyarrow)
    that a forked child would inherit in an undefined state. As with any
    spawned process, the caller's ``__main__`` must be safe to import (the
    ``if __name__ == "__main__":`` guard); a script without it makes the child
    re-run the script and ``start()`` can block.
    """
    context = multiprocessing.get_context("spawn")
    receiver, sender = context.Pipe(duplex=False)
    child = context.Process(
        target=_coacd_child,
        args=(np.asarray(vertices), np.asarray(faces), params.coacd_kwargs(), sender),
        name="coacd",
        daemon=True,
    )
    child.start()
    # Only the child may hold the sending end: when it dies, recv() sees EOF.
    sender.close()
    timed_out = not receiver.poll(params.timeout_s)
    try:
        if timed_out:
            return [], f"CoACD timed out after {params.timeout_s:g} s", True
        try:
            status, payload = receiver.recv()
        except EOFError:
            child.join(timeout=5)
            return [], f"CoACD process died (exit code {child.exitcode})", False
        if status != "ok":
            return [], f"CoACD raised {payload}", False
        return payload, None, False
    finally:
        receiver.close()
        # A child that answered is exiting on its own; one that timed out is
        # killed at once, since its budget is spent.
        child.join(timeout=0 if timed_out else 5)
        if child.is_alive():
            child.kill()
            child.join()


def _coacd_child(vertices: np.ndarray, faces: np.ndarray, coacd_kwargs: dict, sender) -> None:
    """Child-process body: run CoACD and send ('ok', parts) or ('error', text)."""
    try:
        import coacd

        coacd.set_log_level("error")  # CoACD logs every step at info level
        raw = coacd.run_coacd(coacd.Mesh(vertices, faces), **coacd_kwargs)
        sender.send(("ok", [(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)) for v, f in raw]))
    except Exception as error:  # report any Python-level failure rather than dying silently
        sender.send(("error", f"{type(error).__name__}: {error}"))
    finally:
        sender.close()


def _connected_pieces(vertices: np.ndarray, faces: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Split a mesh into the connected components of its face–vertex index
    graph, ordered by their first face; each with its own re-indexed vertices.

    On a pre-decomposed OBJ read by ``read_obj_exact`` (no vertices merged)
    each ``o``/``g`` piece is exactly one component.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    count = len(vertices)
    rows = np.concatenate([faces[:, 0], faces[:, 1]])
    cols = np.concatenate([faces[:, 1], faces[:, 2]])
    graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(count, count))
    _, vertex_label = connected_components(graph, directed=False)
    face_label = vertex_label[faces[:, 0]]
    _, first_face = np.unique(face_label, return_index=True)
    pieces = []
    for label in face_label[np.sort(first_face)]:
        piece_faces = faces[face_label == label]
        used, local_faces = np.unique(piece_faces, return_inverse=True)
        pieces.append((vertices[used], local_faces.reshape(-1, 3).astype(np.int64)))
    return pieces


def _convex_hulls(pieces: list[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each piece's convex hull (trimesh/qhull, outward winding), slivers and
    flat pieces dropped, so every part is a valid convex solid."""
    import trimesh

    hulls = []
    for piece_vertices, piece_faces in pieces:
        try:
            hull = trimesh.Trimesh(vertices=piece_vertices, faces=piece_faces, process=False).convex_hull
        except Exception:  # qhull refuses flat or too few points: not a solid part
            continue
        if hull.is_volume and hull.volume >= MIN_PART_VOLUME:
            hulls.append((np.asarray(hull.vertices, dtype=np.float64), np.asarray(hull.faces, dtype=np.int64)))
    return hulls


def _parts_to_npz(object_id: str, parts: ConvexParts) -> bytes:
    vertex_offsets = np.cumsum([0] + [len(v) for v, _ in parts.parts], dtype=np.int64)
    face_offsets = np.cumsum([0] + [len(f) for _, f in parts.parts], dtype=np.int64)
    meta = {
        "format": _CACHE_FORMAT,
        "object_id": object_id,
        "params_digest": parts.params_digest,
        "method": parts.method,
        "reason": parts.reason,
        "elapsed_s": parts.elapsed_s,
    }
    buffer = io.BytesIO()
    np.savez_compressed(
        buffer,
        vertices=np.concatenate([v for v, _ in parts.parts] or [np.zeros((0, 3))]).astype("<f8"),
        faces=np.concatenate([f for _, f in parts.parts] or [np.zeros((0, 3))]).astype("<i8"),
        vertex_offsets=vertex_offsets,
        face_offsets=face_offsets,
        meta=np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8),
    )
    return buffer.getvalue()


def _parts_from_npz(data: bytes, object_id: str, params_digest: str) -> ConvexParts:
    """Parse and check a cache entry; raises ValueError (or the reader's own
    error) on anything inconsistent."""
    with np.load(io.BytesIO(data), allow_pickle=False) as arrays:
        meta = json.loads(arrays["meta"].tobytes().decode())
        vertices = arrays["vertices"].astype(np.float64)
        faces = arrays["faces"].astype(np.int64)
        vertex_offsets = arrays["vertex_offsets"]
        face_offsets = arrays["face_offsets"]
    expected = {"format": _CACHE_FORMAT, "object_id": object_id, "params_digest": params_digest}
    for name, value in expected.items():
        if meta.get(name) != value:
            raise BadInput(f"{name} is {meta.get(name)!r}, expected {value!r}")
    if meta.get("method") not in METHODS:
        raise BadInput(f"unknown method {meta.get('method')!r}")
    if (
        vertices.ndim != 2
        or vertices.shape[1:] != (3,)
        or faces.ndim != 2
        or faces.shape[1:] != (3,)
        or len(vertex_offsets) != len(face_offsets)
        or len(vertex_offsets) < 2
        or vertex_offsets[0] != 0
        or face_offsets[0] != 0
        or vertex_offsets[-1] != len(vertices)
        or face_offsets[-1] != len(faces)
        or np.any(np.diff(vertex_offsets) < 1)
        or np.any(np.diff(face_offsets) < 1)
        or not np.isfinite(vertices).all()
    ):
        raise BadInput("inconsistent part arrays")
    parts = []
    for index in range(len(vertex_offsets) - 1):
        part_vertices = vertices[vertex_offsets[index] : vertex_offsets[index + 1]]
        part_faces = faces[face_offsets[index] : face_offsets[index + 1]]
        if part_faces.min() < 0 or part_faces.max() >= len(part_vertices):
            raise BadInput(f"part {index} has face indices out of range")
        parts.append((part_vertices, part_faces))
    return ConvexParts(
        parts=tuple(parts),
        method=meta["method"],
        params_digest=params_digest,
        elapsed_s=float(meta["elapsed_s"]),
        reason=meta["reason"],
    )
