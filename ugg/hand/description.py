"""A hand as described by its MJCF: links, joints, collision primitives, meshes.

This module parses an MJCF (any hand: see ``ugg.hand.registry`` for the
registered ones and what each is read from) into plain frozen dataclasses with
float64 numpy arrays; the torch kinematics, the geometry and the simulator
export are all built from it. Nothing here knows a particular hand: what
differs between hands (the file, the root body, which default classes collide,
the joint order) comes in a :class:`ParseSpec`.

The parser resolves ``<include>`` elements the way MuJoCo does, applies the
default classes, and keeps the subtree under the root body; joints above the
root are held at 0 by rooting the hand there (the ShadowHand's two wrist joints).

Frames: every link frame is the MJCF body frame. ``Link.pos``/``Link.quat`` give
the body frame in its parent's frame (quaternions w, x, y, z); joint axes are in
the link's own frame; all hinge joints of this hand sit at the body origin.
"""

from __future__ import annotations

import hashlib
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ugg.errors import BadInput


@dataclass(frozen=True)
class ParseSpec:
    """What the parser needs to know of one hand's MJCF.

    ``root_body``: the body whose subtree is the hand (its frame is the pose's
    palm frame). ``collision_classes``: the default classes whose geoms are the
    collision geometry (capsules, boxes and convex meshes). ``visual_classes``:
    those whose mesh geoms are display meshes (empty: the collision geometry is
    shown). ``joint_names``: the expected joint order (the MJCF's document order
    under the root); ``None`` accepts the file's.
    """

    root_body: str
    collision_classes: tuple[str, ...]
    visual_classes: tuple[str, ...] = ()
    joint_names: tuple[str, ...] | None = None


@dataclass(frozen=True)
class Joint:
    """A hinge joint at the origin of its child link: rotation by q about ``axis`` (unit, link frame).

    Its dynamics as the MJCF gives them (its own attributes over its default
    class's, MuJoCo's built-in 0 where neither sets one): ``armature`` (kg m²,
    rotor inertia added to the joint's generalised inertia), ``damping``
    (N m s/rad, passive, against the joint velocity) and ``frictionloss``
    (N m, dry friction).
    """

    name: str
    axis: np.ndarray
    lower: float
    upper: float
    armature: float = 0.0
    damping: float = 0.0
    frictionloss: float = 0.0


@dataclass(frozen=True)
class Inertial:
    """Mass (kg) and principal inertia (kg m²) at ``pos``/``quat`` in the link frame."""

    mass: float
    pos: np.ndarray
    quat: np.ndarray
    diaginertia: np.ndarray


@dataclass(frozen=True)
class Link:
    """One MJCF body under the palm. ``parent`` indexes ``HandDescription.links`` (-1 for the root)."""

    name: str
    parent: int
    pos: np.ndarray
    quat: np.ndarray
    joint: Joint | None
    inertial: Inertial


@dataclass(frozen=True)
class Primitive:
    """A collision primitive in its link's frame.

    ``kind`` is ``"capsule"`` (``size`` = radius, half-length of the segment,
    which lies along the primitive's z axis, MuJoCo's convention), ``"box"``
    (``size`` = the three half-extents) or ``"mesh"``: the convex hull of a mesh
    file, as MuJoCo collides meshes (``size`` empty; ``vertices`` (V, 3) and
    triangles ``faces`` (F, 3) of the hull, ``planes`` (P, 4) its distinct face
    planes n . x <= d with unit outward n, all in the primitive's frame).
    ``file`` is the mesh file (``None`` for capsules and boxes).
    """

    name: str
    link: int
    kind: str
    pos: np.ndarray
    quat: np.ndarray
    size: np.ndarray
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    planes: np.ndarray | None = None
    file: Path | None = None


@dataclass(frozen=True)
class VisualMesh:
    """A display mesh: an STL file, scaled by ``scale``, placed at ``pos``/``quat`` in the link frame."""

    name: str
    link: int
    file: Path
    scale: np.ndarray
    pos: np.ndarray
    quat: np.ndarray


@dataclass(frozen=True)
class HandDescription:
    """The parsed hand. Links are in MJCF document order, root first; link ``k + 1`` carries joint ``k``."""

    links: tuple[Link, ...]
    primitives: tuple[Primitive, ...]
    visual_meshes: tuple[VisualMesh, ...]
    source_files: tuple[Path, ...]
    digest: str
    #: Link index pairs (i < j) whose contacts the MJCF excludes (``<contact><exclude>``): they
    #: touch or overlap by design, so self-penetration does not count them and simulators do not collide them.
    excluded_pairs: frozenset[tuple[int, int]] = frozenset()

    @property
    def link_names(self) -> tuple[str, ...]:
        return tuple(link.name for link in self.links)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(link.joint.name for link in self.links if link.joint is not None)


# --------------------------------------------------------------------------- parsing


def _floats(text: str, count: int) -> np.ndarray:
    values = np.array([float(v) for v in text.split()], dtype=np.float64)
    if values.size != count:
        raise BadInput(f"expected {count} numbers, got {text!r}")
    return values


def _resolve_includes(path: Path, read: list[Path]) -> ET.Element:
    """Parse ``path`` with every ``<include file=...>`` replaced by the included root's children."""
    read.append(path)
    root = ET.parse(path).getroot()
    _splice_includes(root, path.parent, read)
    return root


def _splice_includes(element: ET.Element, folder: Path, read: list[Path]) -> None:
    for child in list(element):
        if child.tag == "include":
            included = _resolve_includes(folder / child.attrib["file"], read)
            position = list(element).index(child)
            element.remove(child)
            for offset, grandchild in enumerate(list(included)):
                element.insert(position + offset, grandchild)
        else:
            _splice_includes(child, folder, read)


class _Defaults:
    """MJCF default classes: attribute values per (class, element tag), inherited down the class tree."""

    def __init__(self, root: ET.Element):
        self._classes: dict[str, dict[str, dict[str, str]]] = {}
        for default in root.findall("default"):
            self._collect(default, "main", {})

    def _collect(self, default: ET.Element, name: str, inherited: dict[str, dict[str, str]]) -> None:
        attrs = {tag: dict(values) for tag, values in inherited.items()}
        for child in default:
            if child.tag != "default":
                attrs.setdefault(child.tag, {}).update(child.attrib)
        self._classes[name] = attrs
        for child in default:
            if child.tag == "default":
                self._collect(child, child.attrib["class"], attrs)

    def attributes(self, element: ET.Element, inherited_class: str) -> dict[str, str]:
        """The element's effective attributes: its class's defaults overridden by its own."""
        name = element.attrib.get("class", inherited_class)
        if name not in self._classes:
            raise BadInput(f"unknown default class {name!r}")
        merged = dict(self._classes[name].get(element.tag, {}))
        merged.update(element.attrib)
        merged["class"] = name
        return merged


def _quat_from_axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


class _Compiler:
    """The ``<compiler>`` settings that change how numbers in the file are read."""

    def __init__(self, root: ET.Element, scene_folder: Path):
        compiler = root.find("compiler")
        attrib = compiler.attrib if compiler is not None else {}
        if attrib.get("coordinate", "local") != "local":
            raise BadInput("only local MJCF coordinates are supported")
        self.angle_scale = 1.0 if attrib.get("angle", "degree") == "radian" else math.pi / 180.0
        self.meshdir = scene_folder / attrib.get("meshdir", "")

    def orientation(self, attrs: dict[str, str], what: str) -> np.ndarray:
        """The unit quaternion (w, x, y, z) of an element's frame, from whichever attribute sets it."""
        given = [key for key in ("quat", "axisangle", "euler", "xyaxes", "zaxis") if key in attrs]
        if len(given) > 1:
            raise BadInput(f"{what}: more than one orientation attribute {given}")
        if not given:
            return np.array([1.0, 0.0, 0.0, 0.0])
        key = given[0]
        if key == "quat":
            quat = _floats(attrs["quat"], 4)
            return quat / np.linalg.norm(quat)
        if key == "axisangle":
            values = _floats(attrs["axisangle"], 4)
            return _quat_from_axis_angle(values[:3], values[3] * self.angle_scale)
        raise BadInput(f"{what}: orientation attribute {key!r} is not supported by this parser")


def _non_negative(attrs: dict[str, str], key: str, what: str) -> float:
    """A scalar joint attribute (MuJoCo's default 0 when unset), refused when negative."""
    value = float(_floats(attrs.get(key, "0"), 1)[0])
    if not value >= 0:
        raise BadInput(f"joint {what}: {key} must be non-negative, got {value}")
    return value


def _inertial(body: ET.Element, compiler: _Compiler, name: str) -> Inertial:
    element = body.find("inertial")
    if element is None or "diaginertia" not in element.attrib:
        raise BadInput(f"body {name}: expected an <inertial> with diaginertia")
    return Inertial(
        mass=float(element.attrib["mass"]),
        pos=_floats(element.attrib.get("pos", "0 0 0"), 3),
        quat=compiler.orientation(element.attrib, f"{name} inertial"),
        diaginertia=_floats(element.attrib["diaginertia"], 3),
    )


def _convex_hull(vertices: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(hull vertices (V, 3), hull triangles (F, 3), distinct face planes (P, 4)) of a point set."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(vertices)
    used = np.unique(hull.simplices)
    remap = np.full(len(vertices), -1)
    remap[used] = np.arange(len(used))
    planes = []
    for equation in hull.equations:  # n . x + offset <= 0 inside, n unit outward
        plane = np.concatenate([equation[:3], [-equation[3]]])
        if not any(np.allclose(plane, other, atol=1e-9) for other in planes):
            planes.append(plane)
    if len(used) < 4:
        raise BadInput(f"mesh {what}: a convex hull needs at least 4 vertices")
    return vertices[used].copy(), remap[hull.simplices], np.array(planes)


def _read_obj_vertices(path: Path) -> np.ndarray:
    """The vertex positions of a Wavefront OBJ file (extra per-vertex numbers, such as colours, ignored)."""
    rows = [line.split()[1:4] for line in path.read_text().splitlines() if line.startswith("v ")]
    if not rows:
        raise BadInput(f"{path}: no vertices")
    return np.array(rows, dtype=np.float64)


def _mesh_vertices(path: Path, scale: np.ndarray) -> np.ndarray:
    if path.suffix.lower() == ".obj":
        vertices = _read_obj_vertices(path)
    else:
        import trimesh

        vertices = np.asarray(trimesh.load(path, force="mesh").vertices, dtype=np.float64)
    return vertices * scale


def parse_hand(scene: Path, spec: ParseSpec) -> HandDescription:
    """Parse the hand rooted at ``spec.root_body`` out of an MJCF scene that holds it."""
    read: list[Path] = []
    root = _resolve_includes(scene, read)
    compiler = _Compiler(root, scene.parent)
    defaults = _Defaults(root)
    meshes = {
        mesh.attrib["name"]: (compiler.meshdir / mesh.attrib["file"], _floats(mesh.attrib.get("scale", "1 1 1"), 3))
        for mesh in root.iter("mesh")
        if "name" in mesh.attrib
    }

    # The root inherits the default class of the enclosing bodies (childclass).
    palm, palm_class = None, "main"
    stack: list[tuple[ET.Element, str]] = [(body, "main") for body in root.find("worldbody").findall("body")]
    while stack:
        body, inherited = stack.pop()
        inherited = body.attrib.get("childclass", inherited)
        if body.attrib.get("name") == spec.root_body:
            palm, palm_class = body, inherited
            break
        stack.extend((child, inherited) for child in body.findall("body"))
    if palm is None:
        raise BadInput(f"no body named {spec.root_body} in {scene}")

    links: list[Link] = []
    primitives: list[Primitive] = []
    visuals: list[VisualMesh] = []
    collision_meshes: list[Path] = []

    def visit(body: ET.Element, parent: int, inherited: str) -> None:
        inherited = body.attrib.get("childclass", inherited)
        name = body.attrib["name"]
        index = len(links)
        joints = body.findall("joint")
        joint = None
        # The root's own joint (the ShadowHand's wrist joint WRJ0) is held at 0 by rooting the hand there.
        if parent >= 0:
            if len(joints) != 1:
                raise BadInput(f"body {name}: expected exactly one joint, found {len(joints)}")
            attrs = defaults.attributes(joints[0], inherited)
            if attrs.get("type", "hinge") != "hinge":
                raise BadInput(f"joint {attrs['name']}: only hinge joints are supported")
            if np.any(_floats(attrs.get("pos", "0 0 0"), 3) != 0):
                raise BadInput(f"joint {attrs['name']}: joints off the body origin are not supported")
            if attrs.get("limited", "false") != "true":
                raise BadInput(f"joint {attrs['name']}: expected a limited joint")
            axis = _floats(attrs.get("axis", "0 0 1"), 3)
            lower, upper = _floats(attrs["range"], 2) * compiler.angle_scale
            joint = Joint(
                attrs["name"], axis / np.linalg.norm(axis), float(lower), float(upper),
                armature=_non_negative(attrs, "armature", attrs["name"]),
                damping=_non_negative(attrs, "damping", attrs["name"]),
                frictionloss=_non_negative(attrs, "frictionloss", attrs["name"]),
            )
        links.append(
            Link(
                name=name,
                parent=parent,
                pos=_floats(body.attrib.get("pos", "0 0 0"), 3),
                quat=compiler.orientation(body.attrib, name),
                joint=joint,
                inertial=_inertial(body, compiler, name),
            )
        )
        for geom in body.findall("geom"):
            attrs = defaults.attributes(geom, inherited)
            geom_name = attrs.get("name", f"{name}:geom")
            if attrs["class"] in spec.collision_classes:
                kind = attrs.get("type", "sphere")
                if "fromto" in attrs or kind not in ("capsule", "box", "mesh"):
                    raise BadInput(f"geom {geom_name}: expected a capsule, box or mesh given by pos/size")
                pos, quat = _floats(attrs.get("pos", "0 0 0"), 3), compiler.orientation(attrs, geom_name)
                if kind == "mesh":
                    if attrs.get("mesh") not in meshes:
                        raise BadInput(f"geom {geom_name}: unknown mesh {attrs.get('mesh')!r}")
                    file, scale = meshes[attrs["mesh"]]
                    vertices, faces, planes = _convex_hull(_mesh_vertices(file, scale), geom_name)
                    collision_meshes.append(file)
                    primitives.append(
                        Primitive(geom_name, index, kind, pos, quat, np.zeros(0), vertices, faces, planes, file)
                    )
                    continue
                size = _floats(attrs["size"], 2 if kind == "capsule" else 3)
                primitives.append(Primitive(geom_name, index, kind, pos, quat, size))
            elif attrs["class"] in spec.visual_classes:
                file, scale = meshes[attrs["mesh"]]
                visuals.append(
                    VisualMesh(geom_name, index, file, scale, _floats(attrs.get("pos", "0 0 0"), 3),
                               compiler.orientation(attrs, geom_name))
                )
        for child in body.findall("body"):
            visit(child, index, inherited)

    visit(palm, -1, palm_class)
    # The root is the palm frame: its own offset from its parent is not part of the hand.
    links[0] = Link(links[0].name, -1, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), None, links[0].inertial)

    # The digest covers every MJCF file read and the collision mesh files (not the display meshes).
    digest = hashlib.sha256()
    for path in read + sorted(set(collision_meshes)):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    index_of = {link.name: index for index, link in enumerate(links)}
    excluded = set()
    for contact in root.findall("contact"):
        for exclude in contact.findall("exclude"):
            first, second = exclude.attrib.get("body1"), exclude.attrib.get("body2")
            if first in index_of and second in index_of:
                excluded.add(tuple(sorted((index_of[first], index_of[second]))))
    description = HandDescription(
        tuple(links), tuple(primitives), tuple(visuals), tuple(read + sorted(set(collision_meshes))), digest.hexdigest(),
        frozenset(excluded),
    )
    if spec.joint_names is not None and description.joint_names != spec.joint_names:
        raise BadInput(f"the MJCF's joints {description.joint_names} differ from the expected {spec.joint_names}")
    if not description.joint_names:
        raise BadInput(f"{scene}: the body {spec.root_body} has no jointed bodies below it")
    return description
