"""Joint-angle entropy: its bounds, its units and its binning over the joint ranges."""

import numpy as np
import pytest

from ugg.metrics.entropy import joint_angle_entropy
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")


def test_one_pose_repeated_has_zero_entropy():
    joints = np.tile((np.asarray(SHADOW.joint_lower) + np.asarray(SHADOW.joint_upper)) / 2, (50, 1))
    entropy = joint_angle_entropy(joints, SHADOW.joint_lower, SHADOW.joint_upper)
    assert entropy.mean_nats == 0.0 and entropy.std_nats == 0.0


def test_grasps_spread_over_every_bin_reach_ln_100():
    lower, upper = np.asarray(SHADOW.joint_lower), np.asarray(SHADOW.joint_upper)
    centres = (np.arange(100) + 0.5) / 100
    joints = lower + centres[:, None] * (upper - lower)
    entropy = joint_angle_entropy(joints, SHADOW.joint_lower, SHADOW.joint_upper)
    assert entropy.mean_nats == pytest.approx(np.log(100))
    assert entropy.mean_bits == pytest.approx(np.log2(100))
    assert entropy.std_nats == pytest.approx(0.0, abs=1e-12)


def test_two_joints_differ_and_the_std_says_so():
    lower, upper = np.zeros(2), np.ones(2)
    rng = np.random.default_rng(0)
    joints = np.stack([rng.uniform(0, 1, 4000), np.full(4000, 0.3)], axis=1)
    entropy = joint_angle_entropy(joints, lower, upper)
    assert entropy.per_joint_nats[1] == 0.0
    assert entropy.per_joint_nats[0] == pytest.approx(np.log(100), abs=0.03)
    assert entropy.std_nats == pytest.approx(entropy.per_joint_nats[0] / 2)
    assert entropy.std_bits == pytest.approx(entropy.std_nats / np.log(2))


def test_angles_beyond_the_limits_count_in_the_end_bins():
    lower, upper = np.zeros(1), np.ones(1)
    inside = joint_angle_entropy(np.array([[0.0], [1.0]]), lower, upper)
    beyond = joint_angle_entropy(np.array([[-0.5], [1.5]]), lower, upper)
    assert beyond.mean_nats == inside.mean_nats == pytest.approx(np.log(2))


def test_no_grasps_is_refused():
    with pytest.raises(ValueError, match="at least one grasp"):
        joint_angle_entropy(np.zeros((0, 22)), SHADOW.joint_lower, SHADOW.joint_upper)
