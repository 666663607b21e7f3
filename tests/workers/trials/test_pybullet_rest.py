"""``pybullet-gravity-v2.1``: ``-v2`` with a sleep rule, which ends quiet directions early and keeps their labels."""

import numpy as np
import pytest

from workers.trials import make_backend
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

HELD_LABELS = ("dir_held", "dir_contact", "success", "success_all6", "max_penetration_m", "squeezed_qpos", "status")


def _run_counting_steps(name, obj, poses):
    """Labels of ``poses`` by backend ``name`` and the physics steps its engine ran for them."""
    backend = make_backend(name)
    engine = backend.engine_for(obj)
    steps = [0]
    step = engine.step

    def counted(count):
        steps[0] += count
        step(count)

    engine.step = counted
    try:
        return backend.run(obj, poses), steps[0]
    finally:
        backend.close()


def test_a_held_grasp_ends_early_with_the_labels_of_the_full_run(sphere, power_grasp):
    full, full_steps = _run_counting_steps("pybullet-gravity-v2", sphere, power_grasp[None])
    rested, rested_steps = _run_counting_steps("pybullet-gravity-v2.1", sphere, power_grasp[None])
    assert full.dir_held.all() and full_steps == 6 * 200  # -v2: no direction ends before its last step
    assert rested_steps < 0.6 * full_steps
    for column in HELD_LABELS:
        assert np.array_equal(getattr(rested, column), getattr(full, column)), column
    # A quiet object barely moves in the rest of the trial.
    assert np.abs(rested.dir_displacement_m - full.dir_displacement_m).max() < 1e-3
    assert rested.backend == "pybullet-gravity-v2.1" and full.backend == "pybullet-gravity-v2"


def test_dexgraspnet_grasps_keep_their_labels_under_the_sleep_rule(dexgraspnet):
    calibration = next(s for s in dexgraspnet if len(s.poses) >= 6)
    poses = calibration.poses[:6]
    full, full_steps = _run_counting_steps("pybullet-gravity-v2", calibration.obj, poses)
    rested, rested_steps = _run_counting_steps("pybullet-gravity-v2.1", calibration.obj, poses)
    assert full.dir_held.mean() > 0.5  # mostly held grasps: the rule has directions to end early
    assert rested_steps < full_steps
    for column in HELD_LABELS:
        assert np.array_equal(getattr(rested, column), getattr(full, column)), column


@pytest.mark.parametrize("name", ["pybullet-gravity-v2", "pybullet-gravity-v2.1"])
def test_a_slot_is_at_rest_only_after_the_quiet_time(name, sphere, power_grasp):
    from workers.trials.backend import SlotStart
    from workers.trials.prepare import prepare_candidates
    from workers.trials.pybullet_backend import REST_RULE

    backend = make_backend(name)
    engine = backend.engine_for(sphere)
    prepared = prepare_candidates(SHADOW, sphere, power_grasp[None], backend.protocol)
    engine.start(0, SlotStart(prepared.palm_position[0], prepared.palm_quaternion[0], prepared.squeezed_joints[0], 4))
    rest = []
    for _ in range(20):
        engine.step(10)
        rest.append(bool(engine.read([0]).at_rest[0]))
    backend.close()
    if name == "pybullet-gravity-v2":
        assert not any(rest)  # no rule: Bullet's multibodies never sleep within a trial
        return
    first = rest.index(True)
    # Looks every 10 steps; the first quiet look starts the clock, so the earliest rest is 48 steps later.
    quiet_steps = round(REST_RULE["quiet_s"] / backend.protocol.physics_dt_s)
    assert (first + 1) * 10 >= quiet_steps + 10
