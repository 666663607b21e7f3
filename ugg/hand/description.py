"""The ShadowHand as described by its MJCF: links, joints, collision primitives, meshes.

This module is the one source of truth for the hand's structure. It parses the
MJCF shipped as package data of ``gymnasium_robotics`` (no network, no copy in
this repository) into plain frozen dataclasses with float64 numpy arrays; the
torch kinematics, the geometry and the simulator export are all built from it.

Which file is read, and why: ``robot.xml`` holds the bodies and ``shared.xml``
the default classes, but neither declares the compiler settings that give
their numbers a meaning (``angle="radian"``, ``meshdir``); those live only in
the scene files that include them. The loader therefore starts from the reach
scene (``hand/reach.xml``), resolves its ``<include>`` elements the way MuJoCo
does, and keeps the subtree under the ``robot0:palm`` body. The two wrist
joints lie above the palm, so rooting the hand at the palm holds them at 0.

Frames: every link frame is the MJCF body frame. ``Link.pos``/``Link.quat`` give
the body frame in its parent's frame (quaternions w, x, y, z); joint axes are in
the link's own frame; all hinge joints of this hand sit at the body origin.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ugg.conventions import N_FINGER_JOINTS

#: The 22 finger joints in the order of the pose vector (DESIGN §3), as the MJCF
#: names them. The loader checks the file against this tuple.
JOINT_NAMES: tuple[str, ...] = tuple(
    f"robot0:{name}"
    for name in (
        "FFJ3", "FFJ2", "FFJ1", "FFJ0",
        "MFJ3", "MFJ2", "MFJ1", "MFJ0",
        "RFJ3", "RFJ2", "RFJ1", "RFJ0",
        "LFJ4", "LFJ3", "LFJ2", "LFJ1", "LFJ0",
        "THJ4", "THJ3", "THJ2", "THJ1", "THJ0",
    )
)
assert len(JOINT_NAMES) == N_FINGER_JOINTS

ROOT_BODY = "robot0:palm"
COLLISION_CLASS = "robot0:DC_Hand"
VISUAL_CLASS = "robot0:D_Vizual"
_SCENE_FILE = "reach.xml"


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
    which lies along the primitive's z axis, MuJoCo's convention) or ``"box"``
    (``size`` = the three half-extents).
    """

    name: str
    link: int
    kind: str
    pos: np.ndarray
    quat: np.ndarray
    size: np.ndarray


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
    """The parsed hand. Links are in MJCF document order, palm first; link ``k + 1`` carries joint ``k``."""

    links: tuple[Link, ...]
    primitives: tuple[Primitive, ...]
    visual_meshes: tuple[VisualMesh, ...]
    source_files: tuple[Path, ...]
    digest: str

    @property
    def link_names(self) -> tuple[str, ...]:
        return tuple(link.name for link in self.links)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(link.joint.name for link in self.links if link.joint is not None)


def hand_asset_dir() -> Path:
    """The ``envs/assets`` folder of the installed ``gymnasium_robotics``.

    Found from the package's import spec rather than by importing it:
    ``import gymnasium_robotics`` registers every environment and imports
    MuJoCo (a quarter of a second and a printed warning in every worker),
    which a kinematics module has no need for.
    """
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError(
            "gymnasium_robotics is not installed; the ShadowHand model is read from its package data"
        )
    assets = Path(next(iter(spec.submodule_search_locations))) / "envs" / "assets"
    if not (assets / "hand" / "robot.xml").is_file():
        raise FileNotFoundError(f"no ShadowHand MJCF under {assets / 'hand'}")
    return assets


def scene_path() -> Path:
    """The MJCF scene the hand is read from (also loadable by ``mujoco.MjModel.from_xml_path``)."""
    return hand_asset_dir() / "hand" / _SCENE_FILE


# --------------------------------------------------------------------------- parsing


def _floats(text: str, count: int) -> np.ndarray:
    values = np.array([float(v) for v in text.split()], dtype=np.float64)
    if values.size != count:
        raise ValueError(f"expected {count} numbers, got {text!r}")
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
            raise ValueError(f"unknown default class {name!r}")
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
            raise ValueError("only local MJCF coordinates are supported")
        self.angle_scale = 1.0 if attrib.get("angle", "degree") == "radian" else math.pi / 180.0
        self.meshdir = scene_folder / attrib.get("meshdir", "")

    def orientation(self, attrs: dict[str, str], what: str) -> np.ndarray:
        """The unit quaternion (w, x, y, z) of an element's frame, from whichever attribute sets it."""
        given = [key for key in ("quat", "axisangle", "euler", "xyaxes", "zaxis") if key in attrs]
        if len(given) > 1:
            raise ValueError(f"{what}: more than one orientation attribute {given}")
        if not given:
            return np.array([1.0, 0.0, 0.0, 0.0])
        key = given[0]
        if key == "quat":
            quat = _floats(attrs["quat"], 4)
            return quat / np.linalg.norm(quat)
        if key == "axisangle":
            values = _floats(attrs["axisangle"], 4)
            return _quat_from_axis_angle(values[:3], values[3] * self.angle_scale)
        raise ValueError(f"{what}: orientation attribute {key!r} is not supported by this parser")


def _non_negative(attrs: dict[str, str], key: str, what: str) -> float:
    """A scalar joint attribute (MuJoCo's default 0 when unset), refused when negative."""
    value = float(_floats(attrs.get(key, "0"), 1)[0])
    if not value >= 0:
        raise ValueError(f"joint {what}: {key} must be non-negative, got {value}")
    return value


def _inertial(body: ET.Element, compiler: _Compiler, name: str) -> Inertial:
    element = body.find("inertial")
    if element is None or "diaginertia" not in element.attrib:
        raise ValueError(f"body {name}: expected an <inertial> with diaginertia")
    return Inertial(
        mass=float(element.attrib["mass"]),
        pos=_floats(element.attrib.get("pos", "0 0 0"), 3),
        quat=compiler.orientation(element.attrib, f"{name} inertial"),
        diaginertia=_floats(element.attrib["diaginertia"], 3),
    )


def parse_hand(scene: Path) -> HandDescription:
    """Parse the hand rooted at ``robot0:palm`` out of an MJCF scene that includes it."""
    read: list[Path] = []
    root = _resolve_includes(scene, read)
    compiler = _Compiler(root, scene.parent)
    defaults = _Defaults(root)
    meshes = {
        mesh.attrib["name"]: (compiler.meshdir / mesh.attrib["file"], _floats(mesh.attrib.get("scale", "1 1 1"), 3))
        for mesh in root.iter("mesh")
        if "name" in mesh.attrib
    }

    # The palm inherits the default class of the enclosing bodies (childclass).
    palm, palm_class = None, "main"
    stack: list[tuple[ET.Element, str]] = [(body, "main") for body in root.find("worldbody").findall("body")]
    while stack:
        body, inherited = stack.pop()
        inherited = body.attrib.get("childclass", inherited)
        if body.attrib.get("name") == ROOT_BODY:
            palm, palm_class = body, inherited
            break
        stack.extend((child, inherited) for child in body.findall("body"))
    if palm is None:
        raise ValueError(f"no body named {ROOT_BODY} in {scene}")

    links: list[Link] = []
    primitives: list[Primitive] = []
    visuals: list[VisualMesh] = []

    def visit(body: ET.Element, parent: int, inherited: str) -> None:
        inherited = body.attrib.get("childclass", inherited)
        name = body.attrib["name"]
        index = len(links)
        joints = body.findall("joint")
        joint = None
        # The palm's own joint is the wrist joint WRJ0: held at 0 by rooting the hand here.
        if parent >= 0:
            if len(joints) != 1:
                raise ValueError(f"body {name}: expected exactly one joint, found {len(joints)}")
            attrs = defaults.attributes(joints[0], inherited)
            if attrs.get("type", "hinge") != "hinge":
                raise ValueError(f"joint {attrs['name']}: only hinge joints are supported")
            if np.any(_floats(attrs.get("pos", "0 0 0"), 3) != 0):
                raise ValueError(f"joint {attrs['name']}: joints off the body origin are not supported")
            if attrs.get("limited", "false") != "true":
                raise ValueError(f"joint {attrs['name']}: expected a limited joint")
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
            if attrs["class"] == COLLISION_CLASS:
                kind = attrs.get("type", "sphere")
                if "fromto" in attrs or kind not in ("capsule", "box"):
                    raise ValueError(f"geom {geom_name}: expected a capsule or box given by pos/size")
                size = _floats(attrs["size"], 2 if kind == "capsule" else 3)
                primitives.append(
                    Primitive(geom_name, index, kind, _floats(attrs.get("pos", "0 0 0"), 3),
                              compiler.orientation(attrs, geom_name), size)
                )
            elif attrs["class"] == VISUAL_CLASS:
                file, scale = meshes[attrs["mesh"]]
                visuals.append(
                    VisualMesh(geom_name, index, file, scale, _floats(attrs.get("pos", "0 0 0"), 3),
                               compiler.orientation(attrs, geom_name))
                )
        for child in body.findall("body"):
            visit(child, index, inherited)

    visit(palm, -1, palm_class)
    # The palm is the root: its own offset from the wrist is not part of the hand.
    links[0] = Link(links[0].name, -1, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), None, links[0].inertial)

    digest = hashlib.sha256()
    for path in read:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    description = HandDescription(tuple(links), tuple(primitives), tuple(visuals), tuple(read), digest.hexdigest())
    if description.joint_names != JOINT_NAMES:
        raise ValueError(f"the MJCF's finger joints {description.joint_names} differ from JOINT_NAMES")
    return description


@functools.cache
def hand_description() -> HandDescription:
    """The installed ShadowHand, parsed once per process."""
    return parse_hand(scene_path())


def _limits() -> tuple[np.ndarray, np.ndarray]:
    links = hand_description().links[1:]
    lower = np.array([link.joint.lower for link in links])
    upper = np.array([link.joint.upper for link in links])
    lower.setflags(write=False)
    upper.setflags(write=False)
    return lower, upper


def _read_only(values: np.ndarray) -> np.ndarray:
    values.setflags(write=False)
    return values


#: Link names in FK output order (palm first, then MJCF document order).
LINK_NAMES: tuple[str, ...] = hand_description().link_names
#: Joint limits (rad) in JOINT_NAMES order, read from the MJCF; read-only arrays.
JOINT_LOWER, JOINT_UPPER = _limits()
#: The MJCF's joint dynamics in JOINT_NAMES order (read-only): armature (kg m²), damping
#: (N m s/rad), frictionloss (N m).
JOINT_ARMATURE, JOINT_DAMPING, JOINT_FRICTIONLOSS = (
    _read_only(np.array([getattr(link.joint, key) for link in hand_description().links[1:]]))
    for key in ("armature", "damping", "frictionloss")
)
#: Digest of every MJCF file the hand was read from; keys the simulator-export cache.
MJCF_DIGEST: str = hand_description().digest
