"""The exported physics hand, loaded in SAPIEN and PyBullet, matches the torch model."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

import ugg.hand
from ugg.hand.distance import primitive_signed_distances
from ugg.hand.export import (
    default_cache_dir,
    joint_permutation,
    load_in_pybullet,
    load_in_sapien,
    physics_urdf,
    set_pybullet_joint_dynamics,
    set_pybullet_root_pose,
    set_sapien_joint_dynamics,
    urdf_text,
)
from ugg.hand.geometry import points_in_world, primitive_frames, primitives, surface_points
from ugg.hand.kinematics import forward_kinematics
from ugg.hand.rotations import matrix_to_rot6d
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

PRIMS = primitives(SHADOW, torch.device("cpu"), torch.float64)


def random_configurations(count: int, seed: int):
    """(poses (count, 31) float64 tensor, root quaternions wxyz (count, 4))."""
    rng = np.random.default_rng(seed)
    rotation = Rotation.random(count, random_state=rng)
    poses = np.concatenate(
        [
            rng.uniform(-0.3, 0.3, (count, 3)),
            matrix_to_rot6d(rotation.as_matrix()),
            rng.uniform(SHADOW.joint_lower, SHADOW.joint_upper, (count, 22)),
        ],
        axis=1,
    )
    return torch.from_numpy(poses), rotation.as_quat(scalar_first=True)


def rotation_error(a: np.ndarray, b: np.ndarray) -> float:
    return Rotation.from_matrix(a.T @ b).magnitude()


def test_urdf_mirrors_the_mjcf_without_visuals():
    robot = ET.fromstring(urdf_text(SHADOW))
    assert robot.find(".//visual") is None
    assert [link.get("name") for link in robot.findall("link")] == list(SHADOW.link_names)
    joints = robot.findall("joint")
    assert [joint.get("name") for joint in joints] == list(SHADOW.joint_names)
    assert {joint.get("type") for joint in joints} == {"revolute"}
    limits = np.array([[float(j.find("limit").get(key)) for key in ("lower", "upper")] for j in joints])
    np.testing.assert_array_equal(limits, np.stack([SHADOW.joint_lower, SHADOW.joint_upper], 1))
    assert len(robot.findall(".//capsule")) == int(PRIMS.is_capsule.sum()) == 15
    assert len(robot.findall(".//box")) == 3


def test_urdf_is_cached_by_content_outside_the_package(tmp_path, monkeypatch):
    path = physics_urdf(SHADOW, tmp_path)
    assert path.parent == tmp_path and SHADOW.digest[:16] in path.name
    assert path.read_text() == urdf_text(SHADOW)
    written = path.stat().st_mtime_ns
    assert physics_urdf(SHADOW, tmp_path) == path and path.stat().st_mtime_ns == written
    assert list(tmp_path.iterdir()) == [path], "no temporary file left behind"
    assert not list(Path(ugg.hand.__file__).parent.rglob("*.urdf"))

    monkeypatch.setenv("UGG_CACHE_DIR", str(tmp_path / "cache"))
    assert default_cache_dir() == tmp_path / "cache" / "hand"
    monkeypatch.delenv("UGG_CACHE_DIR")
    monkeypatch.setenv("HOME", str(tmp_path))
    assert default_cache_dir() == tmp_path / ".cache" / "ugg-pipeline" / "hand"


def test_joint_permutation_maps_by_name():
    simulator_names = list(reversed(SHADOW.joint_names))
    order = joint_permutation(SHADOW, simulator_names)
    joints = np.arange(22.0)
    simulator_qpos = joints[order]
    assert all(simulator_qpos[i] == SHADOW.joint_names.index(name) for i, name in enumerate(simulator_names))
    back = np.empty(22)
    back[order] = simulator_qpos
    np.testing.assert_array_equal(back, joints)
    with pytest.raises(ValueError):
        joint_permutation(SHADOW, simulator_names[:-1])


def test_joint_dynamics_read_from_the_mjcf_equal_mujocos_compiled_model():
    mujoco = pytest.importorskip("mujoco")
    model = mujoco.MjModel.from_xml_path(str(SHADOW.spec.mjcf_path()))
    dof = [model.jnt_dofadr[model.joint(name).id] for name in SHADOW.joint_names]
    # The values come from the hand's default class (robot0:asset_class, a childclass above the
    # palm): a parser that skipped the defaults would read MuJoCo's built-in zeros.
    np.testing.assert_array_equal(SHADOW.joint_armature, model.dof_armature[dof])
    np.testing.assert_array_equal(SHADOW.joint_damping, model.dof_damping[dof])
    np.testing.assert_array_equal(SHADOW.joint_frictionloss, model.dof_frictionloss[dof])
    assert (SHADOW.joint_armature > 0).all() and (SHADOW.joint_damping > 0).all()


@pytest.fixture(scope="module")
def sapien_hand(tmp_path_factory):
    sapien = pytest.importorskip("sapien")
    # A scene with only the CPU physics system: sapien.Scene() would ask for a renderer.
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    articulation, order = load_in_sapien(SHADOW, scene, tmp_path_factory.mktemp("cache"))
    return sapien, scene, articulation, order


def test_sapien_links_follow_torch_fk(sapien_hand):
    sapien, _, articulation, order = sapien_hand
    poses, quaternions = random_configurations(50, seed=0)
    frames = forward_kinematics(SHADOW, poses)
    links = {link.name: link for link in articulation.get_links()}
    assert set(links) == set(SHADOW.link_names)
    worst_position = worst_angle = 0.0
    for index in range(len(poses)):
        articulation.set_root_pose(sapien.Pose(poses[index, :3].numpy(), quaternions[index]))
        articulation.set_qpos(poses[index, 9:].numpy()[order])
        for link_index, name in enumerate(SHADOW.link_names):
            pose = links[name].entity_pose
            worst_position = max(worst_position, np.abs(pose.p - frames.translation[index, link_index].numpy()).max())
            worst_angle = max(worst_angle, rotation_error(pose.to_transformation_matrix()[:3, :3], frames.rotation[index, link_index].numpy()))
    assert worst_position < 1e-4 and worst_angle < 1e-4


def test_sapien_hand_carries_the_mjcf_joint_armature_and_damping(sapien_hand):
    _, _, articulation, order = sapien_hand
    joints = articulation.get_active_joints()
    armature = np.array([joint.armature.item() for joint in joints])
    damping = np.array([joint.damping for joint in joints])
    np.testing.assert_allclose(armature, SHADOW.joint_armature[order], rtol=1e-6)
    np.testing.assert_allclose(damping, SHADOW.joint_damping[order], rtol=1e-6)
    assert all(joint.stiffness == 0 for joint in joints)


def _inertia_about_joint(name: str) -> float:
    """The moment of inertia (kg m²) of the link a joint moves, about the joint's axis."""
    from ugg.hand.rotations import quaternion_to_matrix

    link = next(link for link in SHADOW.description.links if link.joint is not None and link.joint.name == name)
    axis, inertial = link.joint.axis, link.inertial
    rotation = quaternion_to_matrix(inertial.quat)
    about_centre = axis @ rotation @ np.diag(inertial.diaginertia) @ rotation.T @ axis
    offset = inertial.pos - (inertial.pos @ axis) * axis
    return float(about_centre + inertial.mass * offset @ offset)


STEP_S = 1 / 120


def test_sapien_armature_is_in_the_simulated_joint_dynamics():
    """The armature is simulated, not only stored: the fingertip joint, the other joints held by
    stiff drives, accelerates under a small drive torque as torque / (link inertia + armature)."""
    sapien = pytest.importorskip("sapien")
    name, torque = "robot0:FFJ0", 1e-4
    inertia = _inertia_about_joint(name)
    accelerations = {}
    for armature in (False, True):
        scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
        # The trials' physics step (below 1 ms this PhysX build applies the armature erratically).
        scene.set_timestep(STEP_S)
        articulation, order = load_in_sapien(SHADOW, scene, armature=armature, damping=False)
        for link in articulation.links:
            link.disable_gravity = True
        joints = articulation.get_active_joints()
        # Mid-range, away from the limits (whose constraints would push too).
        middle = ((SHADOW.joint_lower + SHADOW.joint_upper) / 2)[order]
        articulation.set_qpos(middle.astype(np.float32))
        for joint, angle in zip(joints, middle):
            joint.set_drive_properties(1e6, 0.0)
            joint.set_drive_target(float(angle))
        index = [joint.name for joint in joints].index(name)
        # A weak spring 1 rad from its target: the given torque at the start.
        joints[index].set_drive_properties(torque, 0.0)
        joints[index].set_drive_target(float(middle[index]) + 1.0)
        scene.step()
        accelerations[armature] = articulation.qvel[index] / STEP_S
    assert 50 * inertia < SHADOW.joint_armature[SHADOW.joint_names.index(name)]
    np.testing.assert_allclose(accelerations[False], torque / inertia, rtol=0.05)
    np.testing.assert_allclose(accelerations[True], torque / (inertia + SHADOW.joint_armature[SHADOW.joint_names.index(name)]),
                               rtol=0.05)


def test_sapien_joint_dynamics_refuse_a_foreign_joint(sapien_hand):
    class Joint:
        name = "robot0:WRJ0"

    class Articulation:
        def get_active_joints(self):
            return [Joint()]

    with pytest.raises(ValueError, match="WRJ0"):
        set_sapien_joint_dynamics(SHADOW, Articulation())


def test_sapien_collision_shapes_are_the_primitives(sapien_hand):
    sapien, _, articulation, order = sapien_hand
    poses, quaternions = random_configurations(1, seed=1)
    articulation.set_root_pose(sapien.Pose(poses[0, :3].numpy(), quaternions[0]))
    articulation.set_qpos(poses[0, 9:].numpy()[order])
    expected = primitive_frames(forward_kinematics(SHADOW, poses), PRIMS)
    matched = 0
    for link in articulation.get_links():
        for shape in link.get_collision_shapes():
            world = (link.entity_pose * shape.local_pose).to_transformation_matrix()
            centre = np.linalg.norm(expected.translation[0].numpy() - world[:3, 3], axis=1)
            g = int(np.argmin(centre))
            assert centre[g] < 1e-6 and PRIMS.link[g] == SHADOW.link_names.index(link.name)
            rotation = expected.rotation[0, g].numpy()
            if PRIMS.is_capsule[g]:
                # SAPIEN capsules lie along their x axis, MuJoCo's along z.
                assert abs(world[:3, 0] @ rotation[:, 2]) > 1 - 1e-6
                np.testing.assert_allclose([shape.radius, shape.half_length], [PRIMS.radius[g], PRIMS.half_length[g]], rtol=1e-6)
            else:
                assert rotation_error(world[:3, :3], rotation) < 1e-6
                np.testing.assert_allclose(shape.half_size, PRIMS.half_extent[g], rtol=1e-6)
            matched += 1
    assert matched == len(PRIMS.names)


@pytest.fixture(scope="module")
def pybullet_hand(tmp_path_factory):
    pybullet = pytest.importorskip("pybullet")
    client = pybullet.connect(pybullet.DIRECT)
    body, joint_indices = load_in_pybullet(SHADOW, client, tmp_path_factory.mktemp("cache"))
    yield pybullet, client, body, joint_indices
    pybullet.disconnect(client)


def place_in_pybullet(pybullet, client, body, joint_indices, pose: torch.Tensor, quaternion: np.ndarray) -> None:
    set_pybullet_root_pose(client, body, pose[:3].tolist(), quaternion)
    for joint, angle in zip(joint_indices, pose[9:].tolist()):
        pybullet.resetJointState(body, int(joint), angle, physicsClientId=client)


def test_pybullet_hand_takes_the_mjcf_damping(pybullet_hand):
    """jointDamping slows a freely spinning joint (PyBullet applies -damping x velocity as a torque)."""
    pybullet, client, body, joint_indices = pybullet_hand
    joint = int(joint_indices[SHADOW.joint_names.index("robot0:FFJ3")])
    speeds = {}
    for damping in (False, True):
        set_pybullet_joint_dynamics(SHADOW, client, body, joint_indices, damping=damping)
        pybullet.setJointMotorControlArray(body, [int(i) for i in joint_indices], pybullet.VELOCITY_CONTROL,
                                           forces=[0.0] * 22, physicsClientId=client)
        pybullet.resetJointState(body, joint, 0.0, 1.0, physicsClientId=client)
        pybullet.setTimeStep(1e-5, physicsClientId=client)
        pybullet.stepSimulation(physicsClientId=client)
        speeds[damping] = pybullet.getJointState(body, joint, physicsClientId=client)[1]
    set_pybullet_joint_dynamics(SHADOW, client, body, joint_indices, damping=False)
    pybullet.setTimeStep(1 / 240, physicsClientId=client)
    assert speeds[True] < speeds[False] - 1e-3


def test_pybullet_links_follow_torch_fk(pybullet_hand):
    pybullet, client, body, joint_indices = pybullet_hand
    poses, quaternions = random_configurations(50, seed=2)
    frames = forward_kinematics(SHADOW, poses)
    worst_position = worst_angle = 0.0
    for index in range(len(poses)):
        place_in_pybullet(pybullet, client, body, joint_indices, poses[index], quaternions[index])
        # The base: its URDF link frame is the palm.
        position, orientation = pybullet.getBasePositionAndOrientation(body, physicsClientId=client)
        inertial = pybullet.getDynamicsInfo(body, -1, physicsClientId=client)[3:5]
        inverse = pybullet.invertTransform(*inertial)
        palm_position, palm_orientation = pybullet.multiplyTransforms(position, orientation, *inverse)
        placed = [(palm_position, palm_orientation)] + [
            pybullet.getLinkState(body, int(joint), computeForwardKinematics=True, physicsClientId=client)[4:6]
            for joint in joint_indices
        ]
        for link_index, (position, orientation) in enumerate(placed):
            worst_position = max(worst_position, np.abs(np.array(position) - frames.translation[index, link_index].numpy()).max())
            matrix = np.array(pybullet.getMatrixFromQuaternion(orientation)).reshape(3, 3)
            worst_angle = max(worst_angle, rotation_error(matrix, frames.rotation[index, link_index].numpy()))
    assert worst_position < 1e-4 and worst_angle < 1e-4


def test_pybullet_shapes_give_the_torch_distances(pybullet_hand):
    pybullet, client, body, joint_indices = pybullet_hand
    poses, quaternions = random_configurations(1, seed=3)
    place_in_pybullet(pybullet, client, body, joint_indices, poses[0], quaternions[0])
    # Probe points 3 mm outside the hand's surface, measured with a tiny sphere.
    samples = surface_points(SHADOW, 300, seed=4)
    surface, normals = points_in_world(forward_kinematics(SHADOW, poses), samples)
    probes = (surface + 0.003 * normals)[0]
    per_primitive = primitive_signed_distances(SHADOW, poses, probes)[0]
    expected = -per_primitive.amax(-1).numpy()
    nearest_is_capsule = PRIMS.is_capsule[per_primitive.argmax(-1)].numpy()
    probe_radius = 1e-4
    sphere = pybullet.createCollisionShape(pybullet.GEOM_SPHERE, radius=probe_radius, physicsClientId=client)
    probe = pybullet.createMultiBody(baseMass=0, baseCollisionShapeIndex=sphere, physicsClientId=client)
    measured = []
    for point in probes.tolist():
        pybullet.resetBasePositionAndOrientation(probe, point, (0, 0, 0, 1), physicsClientId=client)
        closest = pybullet.getClosestPoints(body, probe, distance=0.05, physicsClientId=client)
        measured.append(min(contact[8] for contact in closest) + probe_radius)
    errors = np.abs(np.array(measured) - expected)
    assert errors[nearest_is_capsule].max() < 1e-6
    # Bullet's box distances are approximate (GJK tolerance): off by up to half a millimetre,
    # where a wrong box size or offset would be off by centimetres.
    assert errors[~nearest_is_capsule].max() < 1e-3
    assert nearest_is_capsule.sum() > 100 and (~nearest_is_capsule).sum() > 20
    pybullet.removeBody(probe, physicsClientId=client)
