"""Both protocol versions in SAPIEN: each reproduces its own labels bit for bit, in one process where
the other version ran in between (SAPIEN's configs are process-wide), and the v2 hand's simulated
joints carry the MJCF armature where v1's carry none."""

import numpy as np
import pytest

from tests.workers.trials.conftest import moved_back
from workers.trials import GravityProtocolV1, GravityProtocolV2, make_backend
from workers.trials.calibration import pushed_off
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

COLUMNS = ("backend", "protocol", "protocol_params", "squeezed_qpos", "dir_contact", "dir_held",
           "dir_displacement_m", "dir_rotation_deg", "max_penetration_m", "pen_sum_m", "success",
           "success_all6", "status")
VERSIONS = {"sapien-gravity-v1": GravityProtocolV1, "sapien-gravity-v2": GravityProtocolV2}


def _labels(name, obj, poses) -> dict:
    backend = make_backend(name)
    try:
        labels = backend.run(obj, poses)
    finally:
        backend.close()
    return {column: np.asarray(getattr(labels, column)) for column in COLUMNS}


def _assert_each_version_reproduces_itself(obj, poses) -> dict:
    first = {name: _labels(name, obj, poses) for name in VERSIONS}
    # Again, in the other order, each after the other version ran.
    again = {name: _labels(name, obj, poses) for name in reversed(VERSIONS)}
    for name in VERSIONS:
        for column in COLUMNS:
            assert np.array_equal(first[name][column], again[name][column]), (name, column)
    v1, v2 = (first[name] for name in VERSIONS)
    assert v1["protocol"][()] == "gravity-6dir-v1" and v2["protocol"][()] == "gravity-6dir-v2"
    # The same candidates (penetration at the pose itself); another squeeze and other physics.
    assert np.array_equal(v1["max_penetration_m"], v2["max_penetration_m"])
    assert not np.array_equal(v1["dir_displacement_m"], v2["dir_displacement_m"])
    return first


def test_each_version_reproduces_its_labels_on_the_sphere(sphere, power_grasp):
    poses = np.concatenate([power_grasp[None], pushed_off(power_grasp[None], seed=1, low_m=0.003, high_m=0.006),
                            moved_back(power_grasp[None], 0.10)])
    labels = _assert_each_version_reproduces_itself(sphere, poses)
    for name in VERSIONS:
        assert labels[name]["success"][0] and not labels[name]["success"][2], name


def test_each_version_reproduces_its_labels_on_dexgraspnet_grasps(dexgraspnet):
    for calibration in (dexgraspnet[0], dexgraspnet[-1]):  # the smallest and the largest object
        _assert_each_version_reproduces_itself(calibration.obj, calibration.poses[:3])


@pytest.mark.parametrize("name", list(VERSIONS))
def test_the_simulated_hand_joints_carry_the_armature_of_the_version(name, sphere, power_grasp):
    from workers.trials.backend import SlotStart
    from workers.trials.prepare import prepare_candidates

    backend = make_backend(name)
    engine = backend.engine_for(sphere)
    prepared = prepare_candidates(SHADOW, sphere, power_grasp[None], backend.protocol)
    engine.start(0, SlotStart(prepared.palm_position[0], prepared.palm_quaternion[0],
                              prepared.squeezed_joints[0], direction=0))
    engine.step(2)
    hand = engine._slots[0].hand  # the articulation this trial simulates
    armature = {joint.name: joint.armature.item() for joint in hand.active_joints}
    expected = SHADOW.joint_armature if backend.protocol.joint_dynamics().armature else np.zeros(len(SHADOW.joint_names))
    np.testing.assert_allclose([armature[joint] for joint in SHADOW.joint_names], expected, rtol=1e-6)
    assert all(joint.damping == backend.protocol.drive_damping for joint in hand.active_joints)
    backend.close()
