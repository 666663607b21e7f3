"""Signed distance to the hand (inside positive) and the energies built on it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ugg.hand.distance import (
    anchor_distance,
    hand_placement,
    hand_signed_distance,
    joint_limit_violation,
    max_penetration,
    pen_sum,
    placed_anchor_distance,
    primitive_signed_distances,
    self_penetration,
)
from ugg.hand.geometry import primitive_frames, primitives
from ugg.hand.kinematics import forward_kinematics
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

DOUBLE = torch.float64


def flat_hand(batch: int = 1, dtype=DOUBLE) -> torch.Tensor:
    """Palm at the origin, identity rotation, all joints 0."""
    pose = torch.zeros(batch, 31, dtype=dtype)
    pose[:, 3], pose[:, 7] = 1, 1
    return pose


def a_pose() -> torch.Tensor:
    """A generic pose: rotated, translated, fingers part-way."""
    rng = np.random.default_rng(7)
    pose = flat_hand()
    angle = 0.7
    pose[0, :3] = torch.tensor([0.05, -0.02, 0.1])
    pose[0, 3:9] = torch.tensor([np.cos(angle), np.sin(angle), 0, -np.sin(angle), np.cos(angle), 0])
    pose[0, 9:] = torch.from_numpy(rng.uniform(SHADOW.joint_lower, SHADOW.joint_upper) * 0.5)
    return pose


def world_points(pose: torch.Tensor, primitive: int, local: torch.Tensor) -> torch.Tensor:
    """Primitive-frame points (N, 3) placed in the world for a single pose."""
    prims = primitives(SHADOW, torch.device("cpu"), DOUBLE)
    frames = primitive_frames(forward_kinematics(SHADOW, pose), prims)
    return local @ frames.rotation[0, primitive].T + frames.translation[0, primitive]


def cases_for(primitive: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Primitive-frame points and their exact inside-positive distances: on, inside, outside."""
    prims = primitives(SHADOW, torch.device("cpu"), DOUBLE)
    if prims.is_capsule[primitive]:
        radius, half = prims.radius[primitive].item(), prims.half_length[primitive].item()
        side = torch.tensor([np.cos(1.1), np.sin(1.1), 0.0], dtype=DOUBLE)
        cases = [
            (radius * side + torch.tensor([0, 0, 0.3 * half]), 0.0),  # on the cylinder
            ((radius + 0.002) * side, -0.002),  # outside the cylinder
            ((radius - 0.003) * side + torch.tensor([0, 0, -0.5 * half]), 0.003),  # inside
            (torch.tensor([0, 0, half + radius], dtype=DOUBLE), 0.0),  # on the top cap
            (torch.tensor([0, 0, -half - radius - 0.004], dtype=DOUBLE), -0.004),  # beyond the bottom cap
            (torch.tensor([0.0, 0.0, 0.2 * half], dtype=DOUBLE), radius),  # on the axis: deepest
        ]
    else:
        extent = prims.half_extent[primitive]
        cases = [
            (torch.tensor([extent[0], 0.2 * extent[1], -0.4 * extent[2]]), 0.0),  # on a face
            (torch.tensor([0.1 * extent[0], -extent[1] - 0.003, 0.0]), -0.003),  # outside a face
            (extent + 0.002, -0.002 * np.sqrt(3)),  # outside a corner
            (torch.tensor([0.0, 0.0, extent[2] - 0.001]), min(0.001, extent[0].item(), extent[1].item())),  # inside
            (torch.zeros(3, dtype=DOUBLE), extent.min().item()),  # the centre
        ]
    points = torch.stack([torch.as_tensor(point, dtype=DOUBLE) for point, _ in cases])
    return points, torch.tensor([distance for _, distance in cases], dtype=DOUBLE)


@pytest.mark.parametrize("primitive", range(18), ids=lambda g: primitives(SHADOW, torch.device("cpu"), DOUBLE).names[g])
def test_each_primitive_on_inside_outside(primitive):
    pose = a_pose()
    local, expected = cases_for(primitive)
    distances = primitive_signed_distances(SHADOW, pose, world_points(pose, primitive, local))[0, :, primitive]
    torch.testing.assert_close(distances, expected, atol=1e-6, rtol=0)


def test_union_is_the_maximum_over_primitives():
    pose = a_pose()
    points = torch.randn(500, 3, dtype=DOUBLE, generator=torch.Generator().manual_seed(0)) * 0.05
    points += forward_kinematics(SHADOW, pose).translation[0].mean(0)
    per_primitive = primitive_signed_distances(SHADOW, pose, points)
    torch.testing.assert_close(hand_signed_distance(SHADOW, pose, points), per_primitive.amax(-1), atol=1e-12, rtol=0)
    assert (per_primitive.amax(-1) > 0).any() and (per_primitive.amax(-1) < 0).any()


def test_float32_follows_float64():
    pose = a_pose()
    points = forward_kinematics(SHADOW, pose).translation[0].mean(0) + 0.04 * torch.randn(
        300, 3, dtype=DOUBLE, generator=torch.Generator().manual_seed(1)
    )
    single = hand_signed_distance(SHADOW, pose.float(), points.float())
    assert single.dtype == torch.float32
    assert (single.double() - hand_signed_distance(SHADOW, pose, points)).abs().max() < 1e-6


def test_gradients_match_finite_differences():
    pose = torch.cat([a_pose(), a_pose() + 0.01])
    generator = torch.Generator().manual_seed(2)
    centre = forward_kinematics(SHADOW, pose).translation[:, 1:].mean(1, keepdim=True)
    points = (centre + 0.03 * torch.randn(2, 16, 3, dtype=DOUBLE, generator=generator)).requires_grad_()
    pose.requires_grad_()
    distances = hand_signed_distance(SHADOW, pose, points)
    assert (distances > 0).any() and (distances < 0).any(), "check points both inside and outside"
    # fast_mode compares random projections of the Jacobians: the same check at a fraction of the cost.
    assert torch.autograd.gradcheck(lambda p, x: hand_signed_distance(SHADOW, p, x), (pose, points), fast_mode=True)
    assert torch.autograd.gradcheck(lambda p: primitive_signed_distances(SHADOW, p, points.detach()), (pose,), fast_mode=True)


def test_penetration_measures():
    pose = flat_hand()
    prims = primitives(SHADOW, torch.device("cpu"), DOUBLE)
    distal = prims.names.index("robot0:C_ffdistal")
    radius = prims.radius[distal].item()
    # One object point on the first fingertip's axis (depth = radius), one 1 mm inside its
    # surface, the rest far away.
    inside = world_points(
        pose, distal, torch.tensor([[0.0, 0.0, 0.0], [0.0, radius - 0.001, 0.0]], dtype=DOUBLE)
    )
    far = torch.tensor([[0.5, 0.5, 0.5], [-0.5, 0.2, 0.1]], dtype=DOUBLE)
    points = torch.cat([inside, far])
    torch.testing.assert_close(max_penetration(SHADOW, pose, points), torch.tensor([radius], dtype=DOUBLE))
    torch.testing.assert_close(pen_sum(SHADOW, pose, points), torch.tensor([radius + 0.001], dtype=DOUBLE))
    assert max_penetration(SHADOW, pose, far).item() == 0 and pen_sum(SHADOW, pose, far).item() == 0


def test_anchor_distance_is_unsigned_distance_to_the_surface():
    pose = flat_hand(2)
    prims = primitives(SHADOW, torch.device("cpu"), DOUBLE)
    distal = prims.names.index("robot0:C_thdistal")
    radius = prims.radius[distal].item()
    local = torch.tensor([[radius + 0.004, 0, 0], [radius - 0.002, 0, 0], [radius, 0, 0]], dtype=DOUBLE)
    anchors = world_points(pose[:1], distal, local).expand(2, 3, 3)
    torch.testing.assert_close(anchor_distance(SHADOW, pose, anchors), torch.tensor([[0.004, 0.002, 0.0]] * 2, dtype=DOUBLE))


@pytest.mark.parametrize("dtype", [torch.float32, DOUBLE])
def test_anchor_distance_from_a_placement_is_the_signed_distance_bit_for_bit(dtype):
    # The seed's anchors (and so the training data) come from anchor_distance: taking it from a
    # placement must not move a bit of its value or gradient, for (B, K, 3) and shared (K, 3) anchors.
    rng = np.random.default_rng(3)
    pose = a_pose().repeat(6, 1).to(dtype)
    pose[:, :3] += torch.as_tensor(rng.normal(0, 0.03, (6, 3)), dtype=dtype)
    pose[:, 9:] = torch.as_tensor(rng.uniform(SHADOW.joint_lower, SHADOW.joint_upper, (6, 22)), dtype=dtype)
    for anchors in (torch.as_tensor(rng.normal(0.05, 0.05, (6, 5, 3)), dtype=dtype),
                    torch.as_tensor(rng.normal(0.05, 0.05, (40, 3)), dtype=dtype)):
        placed, signed = pose.clone().requires_grad_(True), pose.clone().requires_grad_(True)
        prims = primitives(SHADOW, torch.device("cpu"), dtype)
        value = placed_anchor_distance(hand_placement(SHADOW, placed, prims), anchors, prims)
        expected = hand_signed_distance(SHADOW, signed, anchors).abs()
        assert torch.equal(value, expected) and torch.equal(anchor_distance(SHADOW, pose, anchors), expected)
        value.sum().backward()
        expected.sum().backward()
        assert torch.equal(placed.grad, signed.grad)


def test_joint_limit_violation():
    joints = torch.from_numpy(np.stack([SHADOW.joint_lower, SHADOW.joint_upper, (SHADOW.joint_lower + SHADOW.joint_upper) / 2]))
    assert joint_limit_violation(SHADOW, joints).abs().max() == 0
    beyond = joints[2].clone()
    beyond[SHADOW.joint_names.index("robot0:FFJ2")] = SHADOW.joint_lower[SHADOW.joint_names.index("robot0:FFJ2")] - 0.1
    beyond[SHADOW.joint_names.index("robot0:THJ0")] = SHADOW.joint_upper[SHADOW.joint_names.index("robot0:THJ0")] + 0.25
    torch.testing.assert_close(joint_limit_violation(SHADOW, beyond[None]), torch.tensor([0.35], dtype=DOUBLE))


def test_self_penetration_is_zero_apart_and_pushes_crossed_fingers_apart():
    assert self_penetration(SHADOW, flat_hand()).item() == 0
    crossed = flat_hand()
    # First and middle fingers turned 0.1 rad towards each other (FFJ3 < 0 tilts the first finger
    # to -x): their capsules, 2 mm apart when straight, overlap beyond about 1 cm from the knuckles.
    crossed[0, 9 + SHADOW.joint_names.index("robot0:FFJ3")] = -0.1
    crossed[0, 9 + SHADOW.joint_names.index("robot0:MFJ3")] = 0.1
    crossed.requires_grad_()
    energy = self_penetration(SHADOW, crossed)
    assert energy.item() > 0
    (gradient,) = torch.autograd.grad(energy.sum(), crossed)
    assert gradient[0, 9 + SHADOW.joint_names.index("robot0:FFJ3")] < 0  # raising FFJ3 separates them
    assert gradient[0, 9 + SHADOW.joint_names.index("robot0:MFJ3")] > 0
