"""Where object meshes come from: the ``--objects`` argument resolved to files.

``resolve_objects`` accepts four forms (see ``ACCEPTED_FORMS``) and always
returns the same sources in the same order for the same argument, so that an
object set named on the command line is reproducible.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from ugg.errors import BadInput

#: File extensions read as meshes (lower case; matched case-insensitively).
MESH_EXTENSIONS: tuple[str, ...] = (".obj", ".stl", ".ply", ".off", ".glb")

#: Named meshes shipped in ``pybullet_data`` that come first in the builtin set,
#: as (name, path relative to ``pybullet_data.getDataPath()``). Each is the
#: package's full visual mesh; teddy ships only as V-HACD convex pieces, so its
#: pieces are the mesh. A name whose file is missing is left out.
BUILTIN_NAMED: tuple[tuple[str, str], ...] = (
    ("duck", "duck.obj"),
    ("bunny", "bunny.obj"),
    ("teddy", "teddy2_VHACD_CHs.obj"),
    ("mug", "objects/mug.obj"),
    ("torus", "torus/torus_textured.obj"),
    ("shape_sorter", "toys/shape_sorter.obj"),
)

#: Folder names under ``random_urdfs``; each ``NNN`` holds ``NNN.obj`` (pybullet_data
#: ships 000 … 999, procedurally built objects).
_RANDOM_URDF_FOLDER = re.compile(r"^\d{3}$")

ACCEPTED_FORMS = (
    "'builtin' (every pybullet_data mesh), 'builtin:N' (the first N of them), 'builtin:NAME,NAME' (those by name), "
    "a path to a mesh file or a folder of meshes "
    f"({' '.join(MESH_EXTENSIONS)}, searched recursively), "
    "or 'dexgraspnet:DIR' (DIR is DexGraspNet's meshdata folder)"
)


@dataclass(frozen=True)
class MeshSource:
    """One object mesh to prepare.

    ``uri`` is stable across machines for builtin and DexGraspNet sources
    (``builtin:duck.obj``, ``dexgraspnet:<code>``) and names the absolute file
    for path sources (``file:///abs/path.obj``); ``path`` is the local file to
    read. ``pre_normalised`` sources are already in the object frame and are
    used as they are; ``pre_decomposed`` sources are already convex pieces.
    """

    uri: str
    path: str
    name: str
    pre_normalised: bool = False
    pre_decomposed: bool = False


def builtin_sources() -> list[MeshSource]:
    """Every builtin mesh, in the fixed order: ``BUILTIN_NAMED``, then
    ``random_urdfs/000`` … ``random_urdfs/999`` by number."""
    import pybullet_data

    data = Path(pybullet_data.getDataPath())
    sources = []
    for name, relative in BUILTIN_NAMED:
        if (data / relative).is_file():
            sources.append(_builtin(data, relative, name))
    random_urdfs = data / "random_urdfs"
    numbers = sorted(
        entry.name
        for entry in (random_urdfs.iterdir() if random_urdfs.is_dir() else ())
        if _RANDOM_URDF_FOLDER.match(entry.name) and (entry / f"{entry.name}.obj").is_file()
    )
    for number in numbers:
        sources.append(_builtin(data, f"random_urdfs/{number}/{number}.obj", number))
    return sources


def _builtin(data: Path, relative: str, name: str) -> MeshSource:
    return MeshSource(uri=f"builtin:{relative}", path=str(data / relative), name=name)


def resolve_objects(spec: str) -> list[MeshSource]:
    """The mesh sources named by an ``--objects`` argument, in a fixed order.

    Raises ``ValueError`` for a malformed form, a count out of range, a missing
    path, an explicitly named file of an unsupported type, or a folder that
    holds no meshes.
    """
    text = spec.strip()
    if text == "builtin" or text.startswith("builtin:"):
        return _resolve_builtin(text)
    if text.startswith("dexgraspnet:"):
        return _resolve_dexgraspnet(text[len("dexgraspnet:") :])
    if text.startswith("file://"):
        from urllib.parse import unquote, urlparse

        text = unquote(urlparse(text).path)
    path = Path(text).expanduser()
    if path.exists():
        return _resolve_path(path)
    if re.match(r"^[A-Za-z][A-Za-z0-9+.-]+:", text):
        raise BadInput(f"{spec!r}: unknown form; accepted: {ACCEPTED_FORMS}")
    raise BadInput(f"{spec!r}: no such file or folder {str(path)!r}; accepted: {ACCEPTED_FORMS}")


def _resolve_builtin(text: str) -> list[MeshSource]:
    sources = builtin_sources()
    if text == "builtin":
        return sources
    count_text = text[len("builtin:") :]
    if not count_text.isdigit():
        # builtin:NAME,NAME,...: a chosen subset (e.g. an evaluation's held-out objects), in catalogue order.
        names = [name.strip() for name in count_text.split(",") if name.strip()]
        known = {source.name for source in sources}
        unknown = [name for name in names if name not in known]
        if not names or unknown:
            raise BadInput(f"{text!r}: expected 'builtin:N' (a whole number) or 'builtin:NAME,...' of built-in names"
                             f"{'; unknown: ' + ', '.join(unknown[:5]) if unknown else ''}; accepted: {ACCEPTED_FORMS}")
        return [source for source in sources if source.name in set(names)]
    count = int(count_text)
    if not 1 <= count <= len(sources):
        raise BadInput(f"{text!r}: N must be between 1 and {len(sources)} (the builtin meshes available)")
    return sources[:count]


def _resolve_path(path: Path) -> list[MeshSource]:
    if path.is_file():
        if path.suffix.lower() not in MESH_EXTENSIONS:
            raise BadInput(f"{str(path)!r}: unsupported mesh type {path.suffix!r}; expected one of {MESH_EXTENSIONS}")
        absolute = path.resolve()
        return [MeshSource(uri=absolute.as_uri(), path=str(absolute), name=absolute.stem)]
    folder = path.resolve()
    files = sorted(
        (found for found in folder.rglob("*") if found.is_file() and found.suffix.lower() in MESH_EXTENSIONS),
        key=lambda found: found.relative_to(folder).as_posix(),
    )
    if not files:
        raise BadInput(f"{str(path)!r}: no meshes ({' '.join(MESH_EXTENSIONS)}) in this folder or below")
    # The name keeps the sub-folder so that a/cup.obj and b/cup.obj stay apart.
    return [
        MeshSource(uri=found.as_uri(), path=str(found), name=found.relative_to(folder).with_suffix("").as_posix())
        for found in files
    ]


def _resolve_dexgraspnet(directory: str) -> list[MeshSource]:
    """DexGraspNet's ``meshdata/<code>/coacd/decomposed.obj`` layout: meshes
    already normalised to the unit sphere and already split into CoACD pieces."""
    meshdata = Path(directory).expanduser()
    if not meshdata.is_dir():
        raise BadInput(f"'dexgraspnet:{directory}': no such folder {str(meshdata)!r}")
    codes = sorted(entry.name for entry in meshdata.iterdir() if entry.is_dir())
    missing = [code for code in codes if not (meshdata / code / "coacd" / "decomposed.obj").is_file()]
    if missing:
        raise BadInput(
            f"'dexgraspnet:{directory}': {len(missing)} object folder(s) lack coacd/decomposed.obj: "
            + ", ".join(missing[:5])
            + (" …" if len(missing) > 5 else "")
        )
    if not codes:
        raise BadInput(f"'dexgraspnet:{directory}': no object folders in {str(meshdata)!r}")
    return [
        MeshSource(
            uri=f"dexgraspnet:{code}",
            path=os.fspath((meshdata / code / "coacd" / "decomposed.obj").resolve()),
            name=code,
            pre_normalised=True,
            pre_decomposed=True,
        )
        for code in codes
    ]
