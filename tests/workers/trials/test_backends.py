"""Both backends against controls whose outcome is known, on a sphere and on the DexGraspNet sample."""

import numpy as np
import pytest

from workers.trials import GravityProtocol, make_backend

from tests.workers.trials.conftest import moved_back

BACKENDS = ("sapien-gravity-v1", "pybullet-gravity-v1")
THRESHOLD_M = GravityProtocol().penetration_threshold_m


@pytest.fixture(scope="module", params=BACKENDS)
def backend(request):
    backend = make_backend(request.param)
    yield backend
    backend.close()


def test_an_enveloping_power_grasp_holds_in_every_direction(backend, sphere, power_grasp):
    labels = backend.run(sphere, power_grasp[None])
    assert labels.status == ("ok",)
    assert labels.max_penetration_m[0] < THRESHOLD_M
    assert labels.dir_held.all(), labels.dir_displacement_m
    assert labels.success[0] and labels.success_all6[0]
    assert labels.backend == backend.name and labels.protocol_params == backend.protocol.to_json()


def test_a_hand_ten_centimetres_back_fails_every_direction(backend, sphere, power_grasp):
    labels = backend.run(sphere, moved_back(power_grasp[None], 0.10))
    assert labels.max_penetration_m[0] == 0.0
    assert not labels.dir_contact.any() and not labels.dir_held.any()
    assert (labels.dir_displacement_m >= GravityProtocol().held_displacement_m).all()
    assert not labels.success[0] and not labels.success_all6[0]


def test_a_hand_two_centimetres_deep_fails_on_penetration(backend, sphere, power_grasp):
    labels = backend.run(sphere, moved_back(power_grasp[None], -0.02))
    assert labels.status == ("ok",)
    # The palm is 2 cm into the sphere; its box is 2.2 cm thick, so points reach up to 1.1 cm deep.
    assert labels.max_penetration_m[0] > 2 * THRESHOLD_M
    assert not labels.success[0] and not labels.success_all6[0]


def test_dexgraspnet_controls_far_and_deep_fail(backend, dexgraspnet):
    held = [s for s in dexgraspnet if len(s.poses) >= 3][:2]
    for calibration in held:
        poses = calibration.poses[:3]
        far = backend.run(calibration.obj, moved_back(poses, 0.10))
        assert not far.dir_held.any() and not far.success.any()
        deep = backend.run(calibration.obj, moved_back(poses, -0.02))
        assert (deep.max_penetration_m >= THRESHOLD_M).all()
        assert not deep.success.any()
