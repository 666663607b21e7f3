"""Both backends against controls whose outcome is known, on a sphere and on the DexGraspNet sample."""

import numpy as np
import pytest

from tests.workers.trials.conftest import moved_back
from workers.trials import GravityProtocol, make_backend
from workers.trials.calibration import instance_from_parts

BACKENDS = ("sapien-gravity-v2", "pybullet-gravity-v2", "pybullet-gravity-v2.1")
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
    sets = [s for s in dexgraspnet if len(s.poses) >= 2][:2]
    for calibration in sets:
        poses = calibration.poses[:2]
        far = backend.run(calibration.obj, moved_back(poses, 0.10))
        assert not far.dir_held.any() and not far.success.any()
        deep = backend.run(calibration.obj, moved_back(poses, -0.02))
        assert (deep.max_penetration_m >= THRESHOLD_M).all()
        assert not deep.success.any()


def test_an_object_that_cannot_be_built_fails_its_candidates_and_the_next_object_runs(backend, sphere, power_grasp):
    import dataclasses

    two_points = (np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]]), np.zeros((0, 3), np.int64))
    broken = dataclasses.replace(sphere, object_id="broken", parts=(*sphere.parts, two_points))
    labels = backend.run(broken, np.repeat(power_grasp[None], 2, axis=0))
    assert all(status.startswith("error: object not loaded") for status in labels.status), labels.status
    assert not labels.success.any()
    assert backend.run(sphere, power_grasp[None]).success_all6[0]


def test_labels_do_not_depend_on_the_objects_labelled_before(backend, sphere, power_grasp, monkeypatch):
    import trimesh

    import workers.trials.pybullet_backend as pybullet_backend

    # PyBullet replaces its clients every OBJECTS_PER_CLIENT objects: make it happen at each one.
    monkeypatch.setattr(pybullet_backend, "OBJECTS_PER_CLIENT", 1)
    box = trimesh.creation.box((0.05, 0.04, 0.08))
    first = backend.run(sphere, power_grasp[None])
    backend.run(instance_from_parts("box", [(box.vertices, box.faces)]), power_grasp[None])
    again = backend.run(sphere, power_grasp[None])
    for column in ("dir_contact", "dir_held", "dir_displacement_m", "dir_rotation_deg", "squeezed_qpos", "success"):
        assert np.array_equal(getattr(first, column), getattr(again, column)), column


def test_sapien_labels_ignore_other_protocols_in_the_same_process(sphere, power_grasp):
    # SAPIEN's body and shape configs are process-wide: each engine must set its own per trial.
    mine = make_backend("sapien-gravity-v2")
    other = make_backend("sapien-gravity-v2", GravityProtocol(contact_offset_m=0.01, solver_position_iterations=4))
    alone = mine.run(sphere, power_grasp[None])
    theirs = other.run(sphere, power_grasp[None])
    again = mine.run(sphere, power_grasp[None])
    assert not np.array_equal(theirs.dir_displacement_m, alone.dir_displacement_m)  # their settings matter
    assert np.array_equal(again.dir_displacement_m, alone.dir_displacement_m)
    assert np.array_equal(again.dir_rotation_deg, alone.dir_rotation_deg)
