"""CoACD decomposition: real CoACD in a child process, real cache files."""

from __future__ import annotations

import dataclasses
import io
import multiprocessing
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from tests.objects.meshes import DEXGRASPNET_MESHDATA, l_prism, read_obj_groups, write_obj
from ugg.objects.mesh import PreparedMesh, prepare_mesh
from ugg.objects.sources import MeshSource, resolve_objects
from ugg.reference_data import MISSING
from workers.decompose import CoacdParams, ConvexParts, ConvexPartsCache, decompose, load_parts
from workers.storage import Root

#: Low-resolution CoACD settings that split an L-prism in about a second.
CHEAP = CoacdParams(preprocess_resolution=20, resolution=500, mcts_nodes=5, mcts_iterations=20, mcts_max_depth=1, timeout_s=60.0)


def source(path: Path, **flags) -> MeshSource:
    return MeshSource(uri=path.resolve().as_uri(), path=str(path), name=path.stem, **flags)


def prepared_l_prism(folder: Path) -> PreparedMesh:
    vertices, faces = l_prism()
    return prepare_mesh(source(write_obj(folder / "l.obj", vertices, faces)))


def assert_convex_solid(vertices: np.ndarray, faces: np.ndarray) -> None:
    part = trimesh.Trimesh(vertices, faces, process=False)
    assert part.is_volume and part.is_convex
    assert part.volume == pytest.approx(part.convex_hull.volume, rel=1e-9)


def assert_same_parts(a: ConvexParts, b: ConvexParts) -> None:
    assert len(a.parts) == len(b.parts)
    for (va, fa), (vb, fb) in zip(a.parts, b.parts):
        assert va.tobytes() == vb.tobytes() and fa.tobytes() == fb.tobytes()
    assert (a.method, a.params_digest, a.elapsed_s, a.reason) == (b.method, b.params_digest, b.elapsed_s, b.reason)


@pytest.fixture(scope="module")
def l_prism_run(tmp_path_factory):
    """One real CoACD run on an L-prism, shared by the tests that inspect it."""
    folder = tmp_path_factory.mktemp("l-prism")
    prepared = prepared_l_prism(folder)
    cache = ConvexPartsCache(Root.open(folder / "root"))
    parts, cached = decompose(prepared, CHEAP, cache)
    return prepared, cache, parts, cached


def test_non_convex_mesh_gives_several_convex_parts(l_prism_run):
    prepared, cache, parts, cached = l_prism_run

    assert (parts.method, parts.reason, cached) == ("coacd", None, False)
    assert parts.params_digest == CHEAP.digest()
    assert len(parts.parts) >= 2
    for vertices, faces in parts.parts:
        assert vertices.dtype == np.float64 and faces.dtype == np.int64
        assert_convex_solid(vertices, faces)
    # Together the parts cover the L (CoACD's hulls bulge a little at the cut).
    total = sum(trimesh.Trimesh(v, f).volume for v, f in parts.parts)
    assert total == pytest.approx(prepared.volume, rel=0.05)
    assert cache.root.exists(f"cache/coacd/{prepared.object_id}-{CHEAP.digest()}.npz")


def test_second_call_is_a_cache_hit_with_identical_parts(l_prism_run):
    prepared, cache, first, _ = l_prism_run

    started = time.monotonic()
    again, cached = decompose(prepared, CHEAP, cache)
    assert time.monotonic() - started < 1.0  # no CoACD child was started

    assert cached
    assert_same_parts(again, first)  # elapsed_s too: the stored record, not a new run
    # Another process opening the same root sees the same entry.
    assert_same_parts(ConvexPartsCache(Root.open(cache.root.uri)).get(prepared.object_id, CHEAP), first)


def test_other_params_miss_but_the_budget_does_not_matter(l_prism_run):
    prepared, cache, first, _ = l_prism_run
    assert cache.get(prepared.object_id, CoacdParams(threshold=0.05)) is None
    assert_same_parts(cache.get(prepared.object_id, dataclasses.replace(CHEAP, timeout_s=5.0)), first)


def test_timeout_falls_back_to_the_convex_hull(tmp_path):
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3, major_sections=48, minor_sections=16)
    prepared = prepare_mesh(source(write_obj(tmp_path / "torus.obj", torus.vertices, torus.faces)))
    # These settings take about 14 s on this torus on a 2-core machine.
    heavy = CoacdParams(preprocess_resolution=100, resolution=4000, mcts_nodes=30, mcts_iterations=300, mcts_max_depth=4, max_convex_hull=-1, timeout_s=1.0)
    cache = ConvexPartsCache(Root.open(tmp_path / "root"))

    parts, cached = decompose(prepared, heavy, cache)

    assert (parts.method, cached) == ("convex_hull_fallback", False)
    assert parts.reason == "CoACD timed out after 1 s"
    assert 1.0 <= parts.elapsed_s < 6.0  # killed at the budget, not waited for
    (hull_vertices, hull_faces), = parts.parts
    assert_convex_solid(hull_vertices, hull_faces)
    hull = trimesh.Trimesh(prepared.vertices, prepared.faces).convex_hull
    assert trimesh.Trimesh(hull_vertices, hull_faces).volume == pytest.approx(hull.volume, rel=1e-9)
    assert not multiprocessing.active_children()
    # A timeout is not cached: a later run with more time tries again.
    assert cache.get(prepared.object_id, heavy) is None
    # But the fallback is stored under its own name, so a catalogue row can point at parts that exist.
    from workers.decompose import load_parts

    [(stored_vertices, _)] = load_parts(cache.root, cache.key(prepared.object_id, parts.params_digest))
    assert np.array_equal(stored_vertices, hull_vertices)


def test_a_crashing_coacd_falls_back_and_the_caller_survives(tmp_path):
    """A face index far out of range makes CoACD's C++ read wild memory and
    segfault; run in-process it would take the worker down."""
    prepared = prepared_l_prism(tmp_path)
    bad_faces = prepared.faces.copy()
    bad_faces[0, 0] = 100_000_000
    broken = PreparedMesh(
        object_id="00000000deadbeef",
        source=prepared.source,
        vertices=prepared.vertices,
        faces=bad_faces,
        watertight=prepared.watertight,
        volume=prepared.volume,
        params=prepared.params,
    )
    cache = ConvexPartsCache(Root.open(tmp_path / "root"))

    parts, cached = decompose(broken, CHEAP, cache)

    assert (parts.method, cached) == ("convex_hull_fallback", False)
    assert parts.reason.startswith("CoACD process died (exit code -")
    assert len(parts.parts) == 1
    # A crash is a property of the input, so its fallback is cached.
    assert cache.get(broken.object_id, CHEAP).reason == parts.reason


def test_corrupt_cache_entry_is_a_miss_and_is_overwritten(tmp_path):
    prepared = prepared_l_prism(tmp_path)
    cache = ConvexPartsCache(Root.open(tmp_path / "root"))
    key = cache.key(prepared.object_id, CHEAP.digest())
    cache.root.write_bytes_atomic(key, b"PK\x03\x04 this is no longer a zip file")

    assert cache.get(prepared.object_id, CHEAP) is None
    parts, cached = decompose(prepared, CHEAP, cache)

    assert (parts.method, cached) == ("coacd", False)
    assert_same_parts(cache.get(prepared.object_id, CHEAP), parts)


# ---- cache format, without CoACD -----------------------------------------------


def two_box_parts(digest: str) -> ConvexParts:
    boxes = [trimesh.creation.box(extents=(0.2, 0.2, 0.2)), trimesh.creation.box(extents=(0.1, 0.3, 0.1))]
    return ConvexParts(
        parts=tuple((np.asarray(b.vertices, np.float64), np.asarray(b.faces, np.int64)) for b in boxes),
        method="coacd",
        params_digest=digest,
        elapsed_s=1.25,
        reason=None,
    )


def test_cache_round_trip_is_plain_arrays(tmp_path):
    cache = ConvexPartsCache(Root.open(tmp_path))
    parts = two_box_parts(CHEAP.digest())

    key = cache.put("0123456789abcdef", parts)

    assert key == f"cache/coacd/0123456789abcdef-{CHEAP.digest()}.npz"
    assert_same_parts(cache.get("0123456789abcdef", CHEAP), parts)
    assert [v.shape for v, _ in load_parts(cache.root, key)] == [(8, 3), (8, 3)]
    with np.load(io.BytesIO(cache.root.read_bytes(key)), allow_pickle=False) as arrays:
        assert sorted(arrays.files) == ["face_offsets", "faces", "meta", "vertex_offsets", "vertices"]
        assert arrays["vertex_offsets"].tolist() == [0, 8, 16]


def test_truncated_or_mismatched_entries_are_misses(tmp_path):
    cache = ConvexPartsCache(Root.open(tmp_path))
    key = cache.put("0123456789abcdef", two_box_parts(CHEAP.digest()))
    good = cache.root.read_bytes(key)

    cache.root.write_bytes_atomic(key, good[: len(good) // 2])
    assert cache.get("0123456789abcdef", CHEAP) is None
    with pytest.raises(ValueError, match="unreadable"):
        load_parts(cache.root, key)

    # A valid entry of another object stored under this name is not trusted.
    cache.root.write_bytes_atomic(cache.key("fedcba9876543210", CHEAP.digest()), good)
    assert cache.get("fedcba9876543210", CHEAP) is None

    with pytest.raises(ValueError, match="not found"):
        load_parts(cache.root, cache.key("1111111111111111", CHEAP.digest()))


def test_params_digest_and_json():
    assert CoacdParams().threshold == 0.08
    assert CoacdParams(timeout_s=5.0).digest() == CoacdParams().digest()
    assert CoacdParams(seed=1).digest() != CoacdParams().digest()
    assert '"timeout_s": 5.0' in CoacdParams(timeout_s=5.0).to_json()
    assert "timeout_s" not in CoacdParams().coacd_kwargs()


# ---- pre-decomposed sources ------------------------------------------------------


def test_pre_decomposed_source_keeps_its_pieces(tmp_path):
    small, tall = trimesh.creation.box(extents=(0.4, 0.4, 0.4)), trimesh.creation.box(extents=(0.2, 0.2, 0.9))
    lines = []
    for index, (box, offset) in enumerate([(small, 0), (tall, len(small.vertices))]):
        lines.append(f"o convex_{index}")
        lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in box.vertices.tolist()]
        lines += [f"f {a + 1 + offset} {b + 1 + offset} {c + 1 + offset}" for a, b, c in box.faces.tolist()]
    path = tmp_path / "decomposed.obj"
    path.write_text("\n".join(lines) + "\n")
    prepared = prepare_mesh(source(path, pre_normalised=True, pre_decomposed=True))

    parts, cached = decompose(prepared, CHEAP, ConvexPartsCache(Root.open(tmp_path / "root")))

    assert (parts.method, parts.reason, cached) == ("source", None, False)
    assert [trimesh.Trimesh(v, f).volume for v, f in parts.parts] == pytest.approx([0.4**3, 0.2 * 0.2 * 0.9])


@pytest.fixture
def dexgraspnet_meshdata() -> Path:
    if not DEXGRASPNET_MESHDATA.is_dir():
        pytest.skip(MISSING)
    return DEXGRASPNET_MESHDATA


def test_dexgraspnet_pieces_are_the_files(tmp_path, dexgraspnet_meshdata):
    cache = ConvexPartsCache(Root.open(tmp_path))
    for dex in resolve_objects(f"dexgraspnet:{dexgraspnet_meshdata}"):
        groups = read_obj_groups(Path(dex.path))
        prepared = prepare_mesh(dex)

        parts, cached = decompose(prepared, CoacdParams(), cache)

        assert (parts.method, parts.reason, cached) == ("source", None, False)
        assert len(parts.parts) == len(groups)
        for (vertices, faces), group in zip(parts.parts, groups):
            assert_convex_solid(vertices, faces)
            # The hull of a convex piece is made of that piece's own vertices.
            assert {tuple(v) for v in vertices.tolist()} <= {tuple(v) for v in group.tolist()}
        assert decompose(prepared, CoacdParams(), cache)[1]
