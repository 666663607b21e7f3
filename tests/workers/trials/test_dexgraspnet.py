"""Both backends on a subsample of the DexGraspNet sample (validated in Isaac Gym): rates, agreement,
determinism. Full-sample numbers: benchmarks/README.md."""

import numpy as np
import pytest

from workers.trials import GravityProtocol, make_backend

from tests.workers.trials.conftest import dexgraspnet_subsample  # noqa: E402

EVERY = 8  # about 60 of the 494 grasps
LABELS = ("dir_contact", "dir_held", "dir_displacement_m", "dir_rotation_deg", "max_penetration_m", "pen_sum_m",
          "squeezed_qpos", "success", "success_all6", "status")


def _pushed_off(poses: np.ndarray, seed: int) -> np.ndarray:
    """The poses with the palm moved 1 to 3 cm in a seeded random direction each."""
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=(len(poses), 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    out = np.array(poses, np.float64, copy=True)
    out[:, :3] += direction * rng.uniform(0.01, 0.03, size=(len(poses), 1))
    return out


def _run(backend, pairs):
    labels = [backend.run(s.obj, poses) for s, poses in pairs]
    return {name: np.concatenate([np.asarray(getattr(l, name)) for l in labels]) for name in LABELS}


@pytest.fixture(scope="module")
def subsample(dexgraspnet):
    pairs = dexgraspnet_subsample(dexgraspnet, EVERY)
    pushed = [(s, _pushed_off(poses, seed)) for seed, (s, poses) in enumerate(pairs)]
    return pairs, pushed


@pytest.fixture(scope="module")
def labelled(subsample):
    pairs, pushed = subsample
    out = {}
    for name in ("sapien-gravity-v1", "pybullet-gravity-v1"):
        backend = make_backend(name)
        out[name] = (_run(backend, pairs), _run(backend, pushed))
        backend.close()
    return out


def test_sapien_labels_the_validated_grasps_as_successes(labelled):
    grasps, _ = labelled["sapien-gravity-v1"]
    assert (grasps["status"] == "ok").all()
    assert grasps["success"].mean() >= 0.90
    assert grasps["success_all6"].mean() >= 0.75


def test_pybullet_labels_most_validated_grasps_as_successes(labelled):
    grasps, _ = labelled["pybullet-gravity-v1"]
    assert (grasps["status"] == "ok").all()
    assert grasps["success"].mean() >= 0.85


def test_backends_agree_on_the_grasps_and_on_them_pushed_off(labelled):
    sapien, pybullet = labelled["sapien-gravity-v1"], labelled["pybullet-gravity-v1"]
    success = np.concatenate([sapien[0]["success"], sapien[1]["success"]])
    other = np.concatenate([pybullet[0]["success"], pybullet[1]["success"]])
    # The pushed-off half must hold both labels, or agreement would only measure the easy case.
    assert 0.2 < sapien[1]["success"].mean() < 0.8
    assert (success == other).mean() >= 0.90


@pytest.mark.parametrize("name", ["sapien-gravity-v1", "pybullet-gravity-v1"])
def test_same_candidates_give_identical_labels_in_another_run_batch_and_order(name, subsample, labelled):
    pairs, _ = subsample
    first, poses = pairs[0]
    reference = labelled[name][0]
    count = min(len(poses), 4)
    backend = make_backend(name, slots=3)  # another slot count and a fresh engine
    reversed_labels = backend.run(first.obj, poses[:count][::-1])
    for column in LABELS:
        again = np.asarray(getattr(reversed_labels, column))[::-1]
        assert np.array_equal(again, reference[column][:count]), column


def test_sapien_early_stop_keeps_every_label(subsample, labelled):
    pairs, pushed = subsample
    full = make_backend("sapien-gravity-v1", GravityProtocol(early_stop=False))
    some = [pairs[0], pushed[0], pairs[-1]]
    reference = labelled["sapien-gravity-v1"]
    lengths = [len(p) for _, p in pairs]
    rows = [slice(0, lengths[0]), slice(0, lengths[0]), slice(sum(lengths[:-1]), sum(lengths))]
    for (s, poses), part, rows_of in zip(some, (0, 1, 0), rows):
        labels = full.run(s.obj, poses)
        early = {column: reference[part][column][rows_of] for column in ("dir_held", "success", "success_all6")}
        for column, values in early.items():
            assert np.array_equal(np.asarray(getattr(labels, column)), values), column
