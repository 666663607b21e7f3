"""Physics description of the hand for SAPIEN and PyBullet: a generated URDF.

The URDF has the MJCF's link frames (link = body, same names), its hinge axes
and limits (joints keep their MJCF names), the MJCF inertials, and the hand's
collision capsules, boxes and convex meshes as collision shapes (a convex mesh
as an OBJ of its hull written beside the URDF, which both loaders collide as
that convex hull). It has no ``<visual>``
elements: SAPIEN 3's URDF loader needs a render device as soon as one is present.
The root link is the palm, the root of the pose vector; loaders fix it.

Capsules are written as URDF ``<capsule radius length>`` along z, length being
the segment between the cap centres (2 x MuJoCo's half-length): PyBullet reads
them so, and SAPIEN's loader turns them onto its own x-axis capsules.

Joint dynamics: URDF has no joint armature, and neither loader applies what
URDF's ``<dynamics>`` could carry (SAPIEN's drops the friction and sets the
damping as a drive that the trials replace; PyBullet's is overridden by
``changeDynamics``), so the URDF carries none and the MJCF's values
(``Hand.joint_armature``, ``Hand.joint_damping``, ``Hand.joint_frictionloss``)
are set on the loaded hand: in SAPIEN by
:func:`set_sapien_joint_dynamics` (armature exactly; damping as drive damping
against a zero velocity target, which is MuJoCo's passive damping; the
friction loss has no PhysX counterpart: PhysX's joint friction is a unitless
coefficient on the force the joint transmits), in PyBullet by
:func:`set_pybullet_joint_dynamics` (damping only: Bullet's multibody has no
armature, and its joint friction needs the joint's one motor, which the
position drive occupies; Bullet's damping is explicit, unstable on the bare
finger links above a step of about 2e-4 s, so the trials do not use it).

The file is generated into a cache folder, never into the installed package,
named by the digest of the MJCF it was made from and of its own text, so a
changed hand model or a changed generator never reuses a stale file.
"""

from __future__ import annotations

import hashlib
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ugg.errors import BadInput
from ugg.files import atomic_write_bytes
from ugg.hand.registry import Hand
from ugg.hand.rotations import matrix_to_euler_sxyz, quaternion_to_matrix


def default_cache_dir() -> Path:
    """``$UGG_CACHE_DIR/hand`` when that variable is set, else ``~/.cache/ugg-pipeline/hand``."""
    root = os.environ.get("UGG_CACHE_DIR")
    return (Path(root) if root else Path.home() / ".cache" / "ugg-pipeline") / "hand"


def _number(value: float) -> str:
    # 17 significant digits: the file reproduces the float64 model exactly.
    return f"{float(value) + 0.0:.17g}"  # + 0.0 writes -0.0 as 0


def _vector(values) -> str:
    return " ".join(_number(v) for v in values)


def _origin(parent: ET.Element, pos: np.ndarray, quat: np.ndarray) -> None:
    # URDF rpy is roll about x, pitch about y, yaw about z, all about fixed axes:
    # R = Rz(yaw) Ry(pitch) Rx(roll), the static xyz Euler convention.
    rpy = matrix_to_euler_sxyz(quaternion_to_matrix(quat))
    ET.SubElement(parent, "origin", xyz=_vector(pos), rpy=_vector(rpy))


def _mesh_obj_text(primitive) -> str:
    """An OBJ of a convex primitive's hull (17 significant digits: the hull exactly)."""
    lines = [f"v {_vector(vertex)}" for vertex in primitive.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in primitive.faces]
    return "\n".join(lines) + "\n"


def _mesh_file_name(hand: Hand, primitive) -> str:
    text = _mesh_obj_text(primitive)
    return f"{hand.spec.urdf_name}-{primitive.name}-{hashlib.sha256(text.encode()).hexdigest()[:8]}.obj"


def urdf_text(hand: Hand) -> str:
    """The URDF of the hand (deterministic for a given MJCF)."""
    description = hand.description
    robot = ET.Element("robot", name=f"ugg_{hand.spec.urdf_name}")
    for index, link in enumerate(description.links):
        element = ET.SubElement(robot, "link", name=link.name)
        inertial = ET.SubElement(element, "inertial")
        _origin(inertial, link.inertial.pos, link.inertial.quat)
        ET.SubElement(inertial, "mass", value=_number(link.inertial.mass))
        ixx, iyy, izz = link.inertial.diaginertia
        ET.SubElement(inertial, "inertia", ixx=_number(ixx), ixy="0", ixz="0", iyy=_number(iyy), iyz="0", izz=_number(izz))
        for primitive in description.primitives:
            if primitive.link != index:
                continue
            collision = ET.SubElement(element, "collision", name=primitive.name)
            _origin(collision, primitive.pos, primitive.quat)
            geometry = ET.SubElement(collision, "geometry")
            if primitive.kind == "capsule":
                radius, half_length = primitive.size
                ET.SubElement(geometry, "capsule", radius=_number(radius), length=_number(2 * half_length))
            elif primitive.kind == "mesh":
                ET.SubElement(geometry, "mesh", filename=_mesh_file_name(hand, primitive))
            else:
                ET.SubElement(geometry, "box", size=_vector(2 * primitive.size))
    for link in description.links[1:]:
        joint = ET.SubElement(robot, "joint", name=link.joint.name, type="revolute")
        ET.SubElement(joint, "parent", link=description.links[link.parent].name)
        ET.SubElement(joint, "child", link=link.name)
        _origin(joint, link.pos, link.quat)
        ET.SubElement(joint, "axis", xyz=_vector(link.joint.axis))
        ET.SubElement(joint, "limit", lower=_number(link.joint.lower), upper=_number(link.joint.upper))
    ET.indent(robot)
    return ET.tostring(robot, encoding="unicode") + "\n"


def physics_urdf(hand: Hand, cache_dir: str | Path | None = None) -> Path:
    """Path of the hand's URDF in ``cache_dir`` (default ``default_cache_dir()``), written on first use
    with the OBJ files of its convex meshes beside it.

    Written to a temporary file and renamed into place, so concurrent workers
    never read a half-written file; the meshes are written before the URDF that names them.
    """
    text = urdf_text(hand)
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = folder / f"{hand.spec.urdf_name}-{hand.digest[:16]}-{hashlib.sha256(text.encode()).hexdigest()[:8]}.urdf"
    if not path.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        for primitive in hand.description.primitives:
            if primitive.kind == "mesh" and not (folder / _mesh_file_name(hand, primitive)).is_file():
                atomic_write_bytes(folder / _mesh_file_name(hand, primitive), _mesh_obj_text(primitive).encode())
        atomic_write_bytes(path, text.encode())
    return path


def joint_permutation(hand: Hand, simulator_joint_names) -> np.ndarray:
    """Indices ``order`` with ``simulator_qpos = joints[..., order]`` for joints in ``hand.joint_names``
    order, given the simulator's joint names in its own order (e.g. SAPIEN's active joints,
    which come in build order). Back: ``joints[..., order] = simulator_qpos``."""
    names = list(simulator_joint_names)
    if sorted(names) != sorted(hand.joint_names):
        raise BadInput(f"simulator joints {names} are not the {hand.id} hand's joints {hand.joint_names}")
    return np.array([hand.joint_names.index(name) for name in names])


def set_sapien_joint_dynamics(hand: Hand, articulation, *, armature: bool = True, damping: bool = True) -> None:
    """Give a SAPIEN articulation of the hand the MJCF's joint armature and/or damping, by joint name.

    The armature is set as is (kg m², added to each joint's generalised
    inertia, as MuJoCo does). The damping is *added* to each joint drive's
    damping, keeping its stiffness: with a zero velocity target a drive's
    damping is MuJoCo's passive joint damping, so call this after setting the
    drives. Joints that are not the hand's are refused.
    """
    for joint in articulation.get_active_joints():
        if joint.name not in hand.joint_names:
            raise BadInput(f"joint {joint.name!r} is not one of the {hand.id} hand's joints")
        k = hand.joint_names.index(joint.name)
        if armature:
            joint.set_armature(np.array([hand.joint_armature[k]], np.float32))
        if damping:
            joint.set_drive_properties(joint.stiffness, joint.damping + float(hand.joint_damping[k]))


def load_in_sapien(hand: Hand, scene, cache_dir: str | Path | None = None, *, armature: bool = True, damping: bool = True):
    """Load the hand into a SAPIEN 3 scene with its root (palm) fixed and the MJCF's joint dynamics.

    Returns (articulation, order) with ``order`` from ``joint_permutation`` for its
    active joints. Place the palm with ``articulation.set_root_pose``. The
    joints carry the MJCF's armature and damping (:func:`set_sapien_joint_dynamics`)
    unless told otherwise; their drives have no stiffness.
    """
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    articulation = loader.load(str(physics_urdf(hand, cache_dir)))
    set_sapien_joint_dynamics(hand, articulation, armature=armature, damping=damping)
    return articulation, joint_permutation(hand, (joint.name for joint in articulation.get_active_joints()))


def load_in_pybullet(hand: Hand, client: int, cache_dir: str | Path | None = None) -> tuple[int, np.ndarray]:
    """Load the hand into a PyBullet client with its base (palm) fixed and the URDF inertias.

    Returns (body id, joint indices): ``joint_indices[k]`` is PyBullet's index of
    ``hand.joint_names[k]`` (also the index of the link it moves). Place the palm with
    ``set_pybullet_root_pose``, not ``resetBasePositionAndOrientation`` directly.
    """
    import pybullet

    body = pybullet.loadURDF(
        str(physics_urdf(hand, cache_dir)),
        useFixedBase=True,
        flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
        physicsClientId=client,
    )
    names = [
        pybullet.getJointInfo(body, index, physicsClientId=client)[1].decode()
        for index in range(pybullet.getNumJoints(body, physicsClientId=client))
    ]
    return body, np.array([names.index(name) for name in hand.joint_names])


def set_pybullet_joint_dynamics(hand: Hand, client: int, body: int, joint_indices, *, damping: bool = True) -> None:
    """Give the hand loaded by :func:`load_in_pybullet` the MJCF's joint damping (``jointDamping``:
    Bullet applies -damping x joint velocity as a joint torque each step), or none (``damping=False``).

    The MJCF's armature and friction loss cannot be given (see the module docstring).
    """
    import pybullet

    for k, index in enumerate(joint_indices):
        value = float(hand.joint_damping[k]) if damping else 0.0
        pybullet.changeDynamics(body, int(index), jointDamping=value, physicsClientId=client)


def set_pybullet_root_pose(client: int, body: int, translation, quaternion_wxyz) -> None:
    """Put the palm frame at ``translation`` with orientation ``quaternion_wxyz``.

    PyBullet's base pose is that of the base's centre of mass (inertial frame),
    not of its URDF link frame; this composes the palm's inertial offset in.
    """
    import pybullet

    w, x, y, z = quaternion_wxyz
    inertial_position, inertial_orientation = pybullet.getDynamicsInfo(body, -1, physicsClientId=client)[3:5]
    position, orientation = pybullet.multiplyTransforms(
        list(translation), [x, y, z, w], inertial_position, inertial_orientation
    )
    pybullet.resetBasePositionAndOrientation(body, position, orientation, physicsClientId=client)
