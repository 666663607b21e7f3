"""SAPIEN's engine moves one cooked object body from trial to trial: the labels must be those of a body built anew."""

import numpy as np
import pytest

from schemas import GRASPS_TIMING_COLUMNS
from tests.workers.trials.conftest import moved_back
from workers.trials import make_backend
from workers.trials.labels import LABEL_COLUMNS
from workers.trials.sapien_backend import SapienEngine

#: Every label a backend writes except the machine's timing.
COMPARED = tuple(column for column in LABEL_COLUMNS if column not in GRASPS_TIMING_COLUMNS)


@pytest.fixture(scope="module")
def candidates(power_grasp):
    """Grasps that hold, slip, fall at once and start too deep: bodies that sleep, slide and fly off."""
    rng = np.random.default_rng(7)
    jittered = np.repeat(power_grasp[None], 3, axis=0)
    jittered[:, 9:] += rng.normal(scale=0.15, size=(3, 22))
    return np.concatenate([power_grasp[None], moved_back(power_grasp[None], 0.004),
                           moved_back(power_grasp[None], 0.1), moved_back(power_grasp[None], -0.02), jittered])


def _labels(name, sphere, poses, slots):
    backend = make_backend(name, slots=slots)
    try:
        return backend.run(sphere, poses)
    finally:
        backend.close()


def _assert_same(a, b, rows_a=slice(None), rows_b=slice(None)):
    for column in COMPARED:
        x, y = np.asarray(getattr(a, column)), np.asarray(getattr(b, column))
        if x.ndim:  # per-candidate columns; backend, protocol and protocol_params are one value per run
            x, y = x[rows_a], y[rows_b]
        assert x.shape == y.shape and x.tobytes() == y.tobytes(), column


@pytest.mark.parametrize("name", ["sapien-gravity-v1", "sapien-gravity-v2"])
def test_a_moved_object_body_labels_like_one_built_anew(name, sphere, candidates, monkeypatch):
    reused = _labels(name, sphere, candidates, slots=1)
    assert reused.success.any() and not reused.success.all()  # the set has both outcomes

    start = SapienEngine.start

    def start_with_a_new_body(self, slot, trial_start):
        self._release(slot)
        self._objects[slot] = self._build_object()  # what every trial did before the reuse
        start(self, slot, trial_start)

    with monkeypatch.context() as patch:
        patch.setattr(SapienEngine, "start", start_with_a_new_body)
        rebuilt = _labels(name, sphere, candidates, slots=1)
    _assert_same(reused, rebuilt)

    # Nor do the labels depend on which trials a body went through before: reversed order, three slots.
    backwards = _labels(name, sphere, candidates[::-1], slots=3)
    _assert_same(reused, backwards, rows_b=slice(None, None, -1))
