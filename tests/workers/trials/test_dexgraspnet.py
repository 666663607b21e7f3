"""Both backends on the DexGraspNet sample (grasps validated in Isaac Gym): rates, agreement,
determinism, early stop. SAPIEN labels every SAPIEN_EVERY-th grasp of each set (about half the
sample: the whole sample cost this suite 110 s), PyBullet, slower, every EVERY-th. Full-sample numbers of both:
benchmarks/README.md."""

import dataclasses

import numpy as np
import pytest

from tests.workers.trials.conftest import dexgraspnet_subsample
from workers.trials import make_backend
from workers.trials.calibration import moved_back, pushed_off

EVERY = 8  # 66 of the 494 grasps
SAPIEN_EVERY = 2  # 249 (every 2nd of each set); EVERY is a multiple, so PyBullet's grasps are among them
SAPIEN, PYBULLET = "sapien-gravity-v2", "pybullet-gravity-v2.1"
LABELS = ("dir_contact", "dir_held", "dir_displacement_m", "dir_rotation_deg", "max_penetration_m", "pen_sum_m",
          "squeezed_qpos", "success", "success_all6", "status")


def _run(backend, pairs):
    labels = [backend.run(s.obj, poses) for s, poses in pairs]
    return {name: np.concatenate([np.asarray(getattr(label, name)) for label in labels]) for name in LABELS}


@pytest.fixture(scope="module")
def inputs(dexgraspnet):
    """Per backend, the (set, poses) pairs it labels; and every EVERY-th grasp pushed off."""
    subsample = dexgraspnet_subsample(dexgraspnet, EVERY)
    pushed = [(s, pushed_off(poses, seed)) for seed, (s, poses) in enumerate(subsample)]
    return {SAPIEN: dexgraspnet_subsample(dexgraspnet, SAPIEN_EVERY), PYBULLET: subsample}, subsample, pushed


@pytest.fixture(scope="module")
def labelled(inputs):
    grasps, _subsample, pushed = inputs
    out = {}
    for name in (SAPIEN, PYBULLET):
        backend = make_backend(name)
        out[name] = {"grasps": _run(backend, grasps[name]), "pushed": _run(backend, pushed)}
        backend.close()
    out[PYBULLET]["subsample"] = out[PYBULLET]["grasps"]
    # SAPIEN's labels of the subsample are rows of its labels of every SAPIEN_EVERY-th grasp.
    starts = np.cumsum([0] + [len(poses) for _, poses in grasps[SAPIEN]])[:-1]
    rows = np.concatenate([start + np.arange(len(poses))[::EVERY // SAPIEN_EVERY]
                           for start, (_, poses) in zip(starts, grasps[SAPIEN])])
    out[SAPIEN]["subsample"] = {column: values[rows] for column, values in out[SAPIEN]["grasps"].items()}
    return out


def test_sapien_labels_the_validated_grasps_as_successes(inputs, labelled):
    # gravity-6dir-v2's targets (issue 17): grasps Isaac Gym held in all six directions hold here.
    grasps = labelled[SAPIEN]["grasps"]
    assert len(grasps["success"]) == sum(len(poses) for _, poses in inputs[0][SAPIEN]) > 240 and (grasps["status"] == "ok").all()
    assert grasps["success"].mean() >= 0.95
    assert grasps["success_all6"].mean() >= 0.85


def test_sapien_holds_nothing_with_the_palm_10_cm_back(inputs):
    _grasps, subsample, _pushed = inputs
    backend = make_backend(SAPIEN)
    labels = _run(backend, [(s, moved_back(poses, 0.10)) for s, poses in subsample])
    backend.close()
    assert (labels["status"] == "ok").all() and labels["success"].mean() <= 0.01


def test_pybullet_labels_most_validated_grasps_as_successes(labelled):
    grasps = labelled[PYBULLET]["grasps"]
    assert (grasps["status"] == "ok").all()
    assert grasps["success"].mean() >= 0.85


def test_backends_agree_on_the_grasps_and_on_them_pushed_off(labelled):
    sapien, pybullet = labelled[SAPIEN], labelled[PYBULLET]
    # Pushing the palm 1-3 cm breaks most grasps: the pushed half tests the failures.
    assert sapien["pushed"]["success"].mean() < 0.5 * sapien["subsample"]["success"].mean()
    # 66 + 66 candidates sample the agreement to a few per cent; the whole sample's (0.92 on the
    # grasps) is in benchmarks/README.md.
    for part in ("subsample", "pushed"):
        assert (sapien[part]["success"] == pybullet[part]["success"]).mean() >= 0.85, part


@pytest.mark.parametrize("name", [SAPIEN, PYBULLET])
def test_same_candidates_give_identical_labels_in_another_run_batch_and_order(name, inputs, labelled):
    grasps, _, _ = inputs
    first, poses = grasps[name][0]
    count = 4
    backend = make_backend(name, slots=3)  # another slot count and a fresh engine
    reversed_labels = backend.run(first.obj, poses[:count][::-1])
    for column in LABELS:
        again = np.asarray(getattr(reversed_labels, column))[::-1]
        assert np.array_equal(again, labelled[name]["grasps"][column][:count]), column


def test_sapien_early_stop_keeps_every_label(inputs, labelled):
    grasps, _subsample, pushed = inputs
    full = make_backend(SAPIEN, dataclasses.replace(make_backend(SAPIEN).protocol, early_stop=False))
    first, poses = grasps[SAPIEN][0]
    cases = [(first, poses[:16], labelled[SAPIEN]["grasps"], slice(0, len(poses[:16]))),
             (pushed[0][0], pushed[0][1], labelled[SAPIEN]["pushed"], slice(0, len(pushed[0][1])))]
    for obj_set, case_poses, reference, rows in cases:
        labels = full.run(obj_set.obj, case_poses)
        for column in ("dir_held", "success", "success_all6", "max_penetration_m", "squeezed_qpos"):
            assert np.array_equal(np.asarray(getattr(labels, column)), reference[column][rows]), column
