"""Test-time adaptation: on perturbed grasps, penetration and anchor distance both drop, joints stay in limits."""

import numpy as np
import torch

from tests.gen.fixtures import touching_grasps
from ugg.conventions import POSE_JOINTS, POSE_TRANSLATION
from ugg.gen.tta import TTAParams, adapt, tta_terms
from ugg.hand.description import JOINT_LOWER, JOINT_UPPER
from ugg.hand.distance import anchor_distance, pen_sum


def _perturbed():
    """Hands touching the box with their anchors, then pushed 4 mm into it, fingers jittered past their limits."""
    points, pose, anchors = touching_grasps(8, seed=3)
    rng = np.random.default_rng(0)
    inward = -pose[:, POSE_TRANSLATION] / pose[:, POSE_TRANSLATION].norm(dim=-1, keepdim=True)
    pose[:, POSE_TRANSLATION] += 0.004 * inward
    pose[:, POSE_JOINTS] += torch.as_tensor(rng.normal(0, 0.2, (8, 22)), dtype=torch.float32)
    return points, pose, anchors


def test_tta_reduces_penetration_and_anchor_distance_within_joint_limits():
    points, pose, anchors = _perturbed()
    before_pen = pen_sum(pose, points)
    before_gap = anchor_distance(pose, anchors).sum(-1)
    assert (before_pen > 0).sum() >= 4  # the perturbation really penetrates
    adapted = adapt(pose, points, anchors, TTAParams())
    after_pen = pen_sum(adapted, points)
    after_gap = anchor_distance(adapted, anchors).sum(-1)
    assert after_pen.mean() < 0.5 * before_pen.mean()
    assert after_gap.mean() < 0.8 * before_gap.mean()
    joints = adapted[:, POSE_JOINTS].double().numpy()
    assert (joints >= JOINT_LOWER - 1e-6).all() and (joints <= JOINT_UPPER + 1e-6).all()
    total_before = tta_terms(pose, points, anchors).total(TTAParams())
    total_after = tta_terms(adapted, points, anchors).total(TTAParams())
    # The summed loss falls; a hand that started clear of the box may end a little worse (one of these 8 does).
    assert total_after.sum() < 0.5 * total_before.sum()


def test_tta_is_deterministic_and_zero_steps_only_projects():
    points, pose, anchors = _perturbed()
    params = TTAParams(steps=5)
    assert torch.equal(adapt(pose, points, anchors, params), adapt(pose, points, anchors, params))
    projected = adapt(pose, points, anchors, TTAParams(steps=0))
    # only float rounding of the normalisation round trip (/ 0.3 m, * 0.3 m; the limits' affine map)
    assert torch.allclose(projected[:, POSE_TRANSLATION], pose[:, POSE_TRANSLATION], rtol=0, atol=1e-7)
    assert torch.allclose(projected[:, POSE_JOINTS], torch.clamp(pose[:, POSE_JOINTS], torch.as_tensor(JOINT_LOWER, dtype=torch.float32), torch.as_tensor(JOINT_UPPER, dtype=torch.float32)), rtol=0, atol=1e-6)
