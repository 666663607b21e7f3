"""resolve_objects: the --objects forms, their order and their errors."""

from __future__ import annotations

from pathlib import Path

import pybullet_data
import pytest

from ugg.objects.sources import BUILTIN_NAMED, MeshSource, resolve_objects


def test_builtin_is_named_meshes_then_random_urdfs_in_number_order():
    data = Path(pybullet_data.getDataPath())
    named = [name for name, relative in BUILTIN_NAMED if (data / relative).is_file()]
    numbers = sorted(p.parent.name for p in data.glob("random_urdfs/*/*.obj") if p.stem == p.parent.name)

    sources = resolve_objects("builtin")

    assert [s.name for s in sources] == named + numbers
    assert len(numbers) == 1000  # pybullet_data 3.2.x ships random_urdfs/000 … 999
    assert sources[len(named)] == MeshSource(
        uri="builtin:random_urdfs/000/000.obj",
        path=str(data / "random_urdfs/000/000.obj"),
        name="000",
        pre_normalised=False,
        pre_decomposed=False,
    )
    assert all(Path(s.path).is_file() and "_vhacd" not in s.path for s in sources)
    assert len({s.uri for s in sources}) == len(sources)


def test_builtin_n_is_the_first_n_and_stable():
    everything = resolve_objects("builtin")
    assert resolve_objects("builtin:3") == everything[:3]
    assert resolve_objects("builtin:3") == resolve_objects(" builtin:3 ")
    assert resolve_objects(f"builtin:{len(everything)}") == everything
    assert [s.name for s in resolve_objects("builtin:2")] == ["duck", "bunny"]


@pytest.mark.parametrize("spec, message", [("builtin:0", "between 1 and"), ("builtin:100000", "between 1 and"), ("builtin:-1", "whole number"), ("builtin:ten", "whole number")])
def test_builtin_count_out_of_range_or_malformed(spec, message):
    with pytest.raises(ValueError, match=message):
        resolve_objects(spec)


def test_folder_is_searched_recursively_sorted_and_filtered(tmp_path):
    for relative in ["b.obj", "a/z.STL", "a/deep/m.ply", "c.off", "d.glb", "notes.txt", "a/readme.md", "e.obj.bak"]:
        (tmp_path / relative).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / relative).write_text("x")

    sources = resolve_objects(str(tmp_path))

    assert [s.name for s in sources] == ["a/deep/m", "a/z", "b", "c", "d"]
    assert [Path(s.path).name for s in sources] == ["m.ply", "z.STL", "b.obj", "c.off", "d.glb"]
    assert all(s.uri == Path(s.path).as_uri() and not s.pre_normalised and not s.pre_decomposed for s in sources)


def test_single_file_and_file_uri(tmp_path):
    mesh = tmp_path / "cup.obj"
    mesh.write_text("x")
    (source,) = resolve_objects(str(mesh))
    assert source == MeshSource(uri=mesh.resolve().as_uri(), path=str(mesh.resolve()), name="cup")
    assert resolve_objects(mesh.resolve().as_uri()) == [source]


def test_explicit_file_with_unsupported_extension_is_an_error(tmp_path):
    notes = tmp_path / "notes.txt"
    notes.write_text("x")
    with pytest.raises(ValueError, match=r"unsupported mesh type '\.txt'"):
        resolve_objects(str(notes))


def test_missing_path_error_names_it(tmp_path):
    missing = tmp_path / "nowhere" / "mesh.obj"
    with pytest.raises(ValueError, match="no such file or folder") as error:
        resolve_objects(str(missing))
    assert str(missing) in str(error.value)


def test_folder_without_meshes_is_an_error(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(ValueError, match="no meshes"):
        resolve_objects(str(tmp_path))


@pytest.mark.parametrize("spec", ["shapenet:/data", "s3://bucket/meshes"])
def test_unknown_form_lists_the_accepted_forms(spec):
    with pytest.raises(ValueError, match="unknown form") as error:
        resolve_objects(spec)
    for form in ("'builtin'", "'builtin:N'", "dexgraspnet:DIR", ".glb"):
        assert form in str(error.value)


def _fake_meshdata(root: Path, codes: list[str]) -> Path:
    for code in codes:
        (root / code / "coacd").mkdir(parents=True)
        (root / code / "coacd" / "decomposed.obj").write_text("x")
    return root


def test_dexgraspnet_layout(tmp_path):
    meshdata = _fake_meshdata(tmp_path / "meshdata", ["sem-Cup-2", "core-mug-1"])
    (meshdata / "README").write_text("not an object folder")

    sources = resolve_objects(f"dexgraspnet:{meshdata}")

    assert sources == [
        MeshSource(
            uri=f"dexgraspnet:{code}",
            path=str((meshdata / code / "coacd" / "decomposed.obj").resolve()),
            name=code,
            pre_normalised=True,
            pre_decomposed=True,
        )
        for code in ["core-mug-1", "sem-Cup-2"]
    ]


def test_dexgraspnet_folder_missing_its_mesh_is_an_error(tmp_path):
    meshdata = _fake_meshdata(tmp_path / "meshdata", ["core-mug-1"])
    (meshdata / "core-bowl-9").mkdir()
    with pytest.raises(ValueError, match=r"lack coacd/decomposed.obj: core-bowl-9"):
        resolve_objects(f"dexgraspnet:{meshdata}")


def test_dexgraspnet_missing_folder_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="no such folder"):
        resolve_objects(f"dexgraspnet:{tmp_path / 'absent'}")


def test_dexgraspnet_sample(dexgraspnet_meshdata):
    sources = resolve_objects(f"dexgraspnet:{dexgraspnet_meshdata}")
    codes = sorted(p.name for p in dexgraspnet_meshdata.iterdir() if p.is_dir())
    assert [s.name for s in sources] == codes
    assert all(Path(s.path).is_file() for s in sources)


def test_builtin_names_pick_a_subset_in_catalogue_order():
    assert [s.name for s in resolve_objects("builtin:bunny,duck")] == ["duck", "bunny"]
    with pytest.raises(ValueError, match="unknown: nosuchmesh"):
        resolve_objects("builtin:duck,nosuchmesh")
