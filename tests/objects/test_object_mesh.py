"""prepare_mesh, object ids, surface points and stats on real mesh files."""

from __future__ import annotations

import hashlib
import pickle
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from tests.objects.meshes import l_prism, read_obj_groups, write_obj
from ugg.conventions import N_POINTS, NORMALISE_MARGIN, OBJECT_ID_HEX
from ugg.objects.mesh import (
    MeshError,
    PrepareParams,
    mesh_stats,
    object_id_of,
    point_seed,
    prepare_mesh,
    read_obj_exact,
    sample_surface_points,
)
from ugg.objects.sources import MeshSource, resolve_objects


def source(path: Path, **flags) -> MeshSource:
    return MeshSource(uri=path.resolve().as_uri(), path=str(path), name=path.stem, **flags)


def box_file(path: Path, extents=(1.0, 2.0, 3.0), offset=(0.0, 0.0, 0.0)) -> Path:
    box = trimesh.creation.box(extents=extents)
    return write_obj(path, box.vertices + np.asarray(offset), box.faces)


def assert_normalised(vertices: np.ndarray) -> None:
    centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    np.testing.assert_allclose(centre, 0.0, atol=1e-12)
    assert np.linalg.norm(vertices, axis=1).max() == pytest.approx(1 / NORMALISE_MARGIN, rel=1e-12)


def test_normalisation_centres_the_bbox_and_fits_the_margin_sphere(tmp_path):
    prepared = prepare_mesh(source(box_file(tmp_path / "box.obj", extents=(4.0, 2.0, 1.0), offset=(10.0, -3.0, 7.0))))

    assert_normalised(prepared.vertices)
    assert prepared.vertices.dtype == np.float64 and prepared.faces.dtype == np.int64
    assert prepared.watertight
    # A 4 × 2 × 1 box has half-diagonal sqrt(21)/2, which becomes 1/1.03.
    unit = 1 / (NORMALISE_MARGIN * np.sqrt(21) / 2)
    assert prepared.volume == pytest.approx(8.0 * unit**3, rel=1e-9)
    np.testing.assert_allclose(prepared.vertices.max(axis=0), np.array([2.0, 1.0, 0.5]) * unit, rtol=1e-12)
    assert not prepared.vertices.flags.writeable


@settings(max_examples=25, deadline=None)
@given(
    extents=st.tuples(*[st.floats(0.05, 50.0)] * 3),
    offset=st.tuples(*[st.floats(-1e3, 1e3)] * 3),
    rotation=st.integers(0, 2**32 - 1),
    shape=st.sampled_from(["box", "icosphere", "l_prism"]),
)
def test_normalisation_invariants_under_random_affine_maps(tmp_path_factory, extents, offset, rotation, shape):
    if shape == "box":
        mesh = trimesh.creation.box()
        vertices, faces = mesh.vertices, mesh.faces
    elif shape == "icosphere":
        mesh = trimesh.creation.icosphere(subdivisions=1)
        vertices, faces = mesh.vertices, mesh.faces
    else:
        vertices, faces = l_prism()
    matrix = Rotation.random(random_state=rotation).as_matrix() @ np.diag(extents)
    moved = vertices @ matrix.T + np.asarray(offset)
    path = write_obj(tmp_path_factory.mktemp("affine") / f"{shape}.obj", moved, faces)

    prepared = prepare_mesh(source(path))

    assert_normalised(prepared.vertices)
    assert prepared.watertight
    assert prepared.volume > 0
    # Normalisation is a translation and a uniform scaling by 1/(1.03 r), r the
    # largest radius about the bbox centre: the volume scales by its cube.
    centred = moved - (moved.min(axis=0) + moved.max(axis=0)) / 2
    shrink = 1 / (NORMALISE_MARGIN * np.linalg.norm(centred, axis=1).max())
    assert prepared.volume == pytest.approx(abs(trimesh.Trimesh(moved, faces).volume) * shrink**3, rel=1e-6)


def test_repair_merges_seams_and_drops_degenerate_and_duplicate_faces(tmp_path):
    box = trimesh.creation.box()
    # Every face gets its own three vertices (as texture seams do), plus one
    # duplicated face and one zero-area face.
    soup_vertices = box.vertices[box.faces].reshape(-1, 3)
    soup_faces = np.arange(len(soup_vertices)).reshape(-1, 3)
    extra_vertices = np.array([[0.1, 0.1, 0.5], [0.2, 0.2, 0.5], [0.3, 0.3, 0.5]])
    vertices = np.vstack([soup_vertices, extra_vertices])
    faces = np.vstack([soup_faces, soup_faces[:1], [[36, 37, 38]]])

    prepared = prepare_mesh(source(write_obj(tmp_path / "soup.obj", vertices, faces)))

    assert len(prepared.vertices) == 8
    assert len(prepared.faces) == 12
    assert prepared.watertight


def test_object_id_is_the_documented_hash_and_is_stable(tmp_path):
    path = box_file(tmp_path / "box.obj")
    first = prepare_mesh(source(path))
    again = prepare_mesh(source(path))

    serialised = (
        b"ugg-normalised-mesh-v1\n"
        + np.array([len(first.vertices), len(first.faces)], "<u8").tobytes()
        + first.vertices.astype("<f8").tobytes()
        + first.faces.astype("<i8").tobytes()
    )
    assert first.object_id == hashlib.sha256(serialised).hexdigest()[:OBJECT_ID_HEX]
    assert again.object_id == first.object_id
    assert len(first.object_id) == OBJECT_ID_HEX and int(first.object_id, 16) >= 0
    # The same geometry written elsewhere under another name is the same object.
    copy = tmp_path / "elsewhere" / "copy.obj"
    copy.parent.mkdir()
    copy.write_bytes(path.read_bytes())
    assert prepare_mesh(source(copy)).object_id == first.object_id


def test_object_id_changes_when_the_mesh_changes(tmp_path):
    box = trimesh.creation.box()
    moved = box.vertices.copy()
    moved[0] += [0.0, 0.0, -0.01]  # one corner moved by a centimetre of a metre box
    original = prepare_mesh(source(write_obj(tmp_path / "a.obj", box.vertices, box.faces)))
    changed = prepare_mesh(source(write_obj(tmp_path / "b.obj", moved, box.faces)))
    assert changed.object_id != original.object_id


def test_object_id_ignores_the_sign_of_zero():
    vertices = np.array([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0], [6.0, 7.0, 8.0]])
    faces = np.array([[0, 1, 2]])
    flipped = vertices.copy()
    flipped[0, 0] = -0.0
    assert object_id_of(flipped, faces) == object_id_of(vertices, faces)


def test_glb_scene_geometries_are_concatenated_with_their_transforms(tmp_path):
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(extents=(1, 1, 1)), node_name="left", transform=trimesh.transformations.translation_matrix([-2, 0, 0]))
    scene.add_geometry(trimesh.creation.box(extents=(1, 1, 1)), node_name="right", transform=trimesh.transformations.translation_matrix([2, 0, 0]))
    path = tmp_path / "pair.glb"
    path.write_bytes(scene.export(file_type="glb"))

    prepared = prepare_mesh(source(path))

    assert len(prepared.faces) == 24
    extents = prepared.vertices.max(axis=0) - prepared.vertices.min(axis=0)
    # Two unit boxes 4 apart span 5 along x: the transforms were applied.
    assert extents[0] / extents[1] == pytest.approx(5.0)
    assert_normalised(prepared.vertices)


def test_builtin_meshes_prepare():
    for builtin in resolve_objects("builtin:8"):
        prepared = prepare_mesh(builtin)
        assert_normalised(prepared.vertices)
        assert prepared.volume > 0
        assert prepared.source == builtin


# ---- bad meshes -------------------------------------------------------------


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


TETRA = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


@pytest.mark.parametrize(
    "name, content, reason",
    [
        ("corrupt.obj", "this is not a mesh\n\x01\x02 garbage\n", "no triangles could be read"),
        ("empty.obj", "", "empty file"),
        ("nan.obj", TETRA.replace("v 1 0 0", "v nan 0 0"), "not finite"),
        ("inf.obj", TETRA.replace("v 1 0 0", "v inf 0 0"), "not finite"),
        ("flat.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n", "below min_volume"),
        ("sliver.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\n", "no faces left after repair"),
        ("bad-index.obj", "v 0 0 0\nv 1 0 0\nf 1 2 7\n", "unreadable mesh file"),
    ],
)
def test_bad_mesh_raises_mesh_error_naming_the_file(tmp_path, name, content, reason):
    path = _write(tmp_path / name, content)
    with pytest.raises(MeshError, match=reason) as error:
        prepare_mesh(source(path))
    assert name in str(error.value)
    assert error.value.path == str(path)


def test_garbage_binary_glb_is_unreadable(tmp_path):
    path = tmp_path / "noise.glb"
    path.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(MeshError, match="unreadable mesh file") as error:
        prepare_mesh(source(path))
    assert "noise.glb" in str(error.value)


def test_over_the_face_limit(tmp_path):
    path = box_file(tmp_path / "box.obj")
    with pytest.raises(MeshError, match="12 triangles, over the limit of 10") as error:
        prepare_mesh(source(path), PrepareParams(max_faces=10))
    assert "box.obj" in str(error.value)
    assert prepare_mesh(source(path), PrepareParams(max_faces=12)).faces.shape == (12, 3)


def test_missing_file(tmp_path):
    with pytest.raises(MeshError, match="file not found"):
        prepare_mesh(source(tmp_path / "gone.obj"))


def test_mesh_error_survives_pickling():
    error = pickle.loads(pickle.dumps(MeshError("/data/cup.obj", "empty file")))
    assert isinstance(error, MeshError)
    assert (error.path, error.reason, str(error)) == ("/data/cup.obj", "empty file", "/data/cup.obj: empty file")


def test_pre_normalised_source_that_is_not_normalised_is_refused(tmp_path):
    path = box_file(tmp_path / "big.obj", extents=(10.0, 10.0, 10.0))
    with pytest.raises(MeshError, match="claims to be normalised"):
        prepare_mesh(source(path, pre_normalised=True, pre_decomposed=True))


# ---- pre-normalised (DexGraspNet) sources -------------------------------------


def test_dexgraspnet_vertices_are_the_files_bit_for_bit(dexgraspnet_meshdata):
    for dex in resolve_objects(f"dexgraspnet:{dexgraspnet_meshdata}"):
        groups = read_obj_groups(Path(dex.path))
        prepared = prepare_mesh(dex)

        expected = np.concatenate(groups)
        assert prepared.vertices.tobytes() == expected.astype(np.float64).tobytes()
        assert prepared.faces.max() == len(expected) - 1
        assert prepared.watertight  # every CoACD piece is closed
        assert prepared.volume > 0.01


def test_read_obj_exact_fans_polygons_and_resolves_negative_indices(tmp_path):
    path = _write(tmp_path / "quad.obj", "o a\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1 4/1\nf -4 -2 -1\n")
    vertices, faces = read_obj_exact(path)
    assert vertices.shape == (4, 3)
    assert faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 2, 3]]


# ---- surface points, seeds, stats ----------------------------------------------


@pytest.fixture
def prepared_l(tmp_path):
    vertices, faces = l_prism()
    return prepare_mesh(source(write_obj(tmp_path / "l.obj", vertices, faces)))


def test_surface_points_are_seeded_and_on_the_surface(prepared_l):
    scale = 0.1
    points, normals = sample_surface_points(prepared_l.vertices, prepared_l.faces, scale, seed=7)
    again, again_normals = sample_surface_points(prepared_l.vertices, prepared_l.faces, scale, N_POINTS, 7)
    other, _ = sample_surface_points(prepared_l.vertices, prepared_l.faces, scale, seed=8)

    assert points.shape == normals.shape == (N_POINTS, 3)
    assert points.dtype == normals.dtype == np.float32
    assert points.tobytes() == again.tobytes() and normals.tobytes() == again_normals.tobytes()
    assert not np.array_equal(points, other)

    scaled = trimesh.Trimesh(prepared_l.vertices * scale, prepared_l.faces, process=False)
    _, distance, triangle = trimesh.proximity.closest_point(scaled, points.astype(np.float64))
    assert distance.max() < 1e-7  # float32 rounding of points ~0.1 m
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    # Each normal is the outward normal of the face the point lies on.
    assert (np.einsum("ij,ij->i", normals, scaled.face_normals[triangle]) > 0.999).mean() > 0.99


def test_surface_points_are_area_weighted(prepared_l):
    points, _ = sample_surface_points(prepared_l.vertices, prepared_l.faces, 1.0, n=20000, seed=0)
    mesh = trimesh.Trimesh(prepared_l.vertices, prepared_l.faces, process=False)
    z = points[:, 2]
    # The two L-shaped caps carry 2 × 3 of the 3 × 2 + 8 × 0.6 unit² surface.
    cap_share = np.isclose(z, mesh.vertices[:, 2].min(), atol=1e-6).mean() + np.isclose(z, mesh.vertices[:, 2].max(), atol=1e-6).mean()
    assert cap_share == pytest.approx(6 / (6 + 8 * 0.6), abs=0.015)


def test_point_seed_is_stable_and_distinguishes_its_inputs():
    seed = point_seed("0123456789abcdef", 0.08)
    assert seed == point_seed("0123456789abcdef", 0.08, base_seed=0)
    assert 0 <= seed < 2**63
    assert len({seed, point_seed("0123456789abcdef", 0.1), point_seed("0123456789abcdef", 0.08, 1), point_seed("fedcba9876543210", 0.08)}) == 4
    # Pinned value: a changed derivation would silently change every catalogue.
    text = "ugg-surface-points-v1:0123456789abcdef:0.08:0"
    assert seed == int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") >> 1


def test_mesh_stats_at_a_scale(tmp_path):
    prepared = prepare_mesh(source(box_file(tmp_path / "box.obj", extents=(2.0, 2.0, 2.0))))
    bbox, volume = mesh_stats(prepared.vertices, prepared.faces, 0.1)
    half = 0.1 / (NORMALISE_MARGIN * np.sqrt(3))
    np.testing.assert_allclose(bbox, [-half, -half, -half, half, half, half], rtol=1e-12)
    assert volume == pytest.approx((2 * half) ** 3, rel=1e-9)
    assert volume == pytest.approx(prepared.volume * 0.1**3, rel=1e-12)


def test_mesh_stats_of_an_open_mesh_use_the_convex_hull(tmp_path):
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    open_box = write_obj(tmp_path / "open.obj", box.vertices, box.faces[2:])  # one side missing
    prepared = prepare_mesh(source(open_box))
    assert not prepared.watertight
    _, volume = mesh_stats(prepared.vertices, prepared.faces, 1.0)
    assert volume == pytest.approx((2 / (NORMALISE_MARGIN * np.sqrt(3))) ** 3, rel=1e-9)


def test_params_json_and_digest():
    params = PrepareParams()
    assert '"max_faces": 200000' in params.to_json()
    assert params.digest() == PrepareParams().digest()
    assert params.digest() != PrepareParams(min_volume=1e-5).digest()
