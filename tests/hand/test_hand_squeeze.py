"""Squeeze on DexGraspNet grasps: touching fingertips go inward, the rest stays, limits hold."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from ugg.hand.kinematics import forward_kinematics, kinematic_tree
from ugg.hand.squeeze import SqueezeParams, contact_jacobian, find_contacts, squeeze
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

LOWER, UPPER = torch.tensor(SHADOW.joint_lower), torch.tensor(SHADOW.joint_upper)
FINGERTIPS = torch.tensor([name.endswith("distal") for name in SHADOW.link_names])


def grasps_at(objects, scale: float):
    """(poses, object points, normals) per object for its grasps at one scale, float64."""
    for sample in objects:
        chosen = np.isclose(sample.scales, scale)
        yield (
            torch.from_numpy(sample.poses[chosen]).double(),
            torch.from_numpy(sample.points * scale),
            torch.from_numpy(sample.normals),
        )


def within_limits(poses: torch.Tensor) -> torch.Tensor:
    """DexGraspNet's grasps exceed the MJCF limits by up to 0.58 rad (its limit energy is soft)."""
    poses = poses.clone()
    poses[:, 9:] = poses[:, 9:].clamp(LOWER, UPPER)
    return poses


def place(poses: torch.Tensor, joints: torch.Tensor, link_points: torch.Tensor) -> torch.Tensor:
    """World position (B, L, 3) of one link-frame point per link at poses with new joints."""
    moved = poses.clone()
    moved[:, 9:] = joints
    frames = forward_kinematics(SHADOW, moved)
    return (frames.rotation @ link_points[..., None]).squeeze(-1) + frames.translation


def test_contact_jacobian_matches_autograd():
    generator = torch.Generator().manual_seed(0)
    pose = torch.zeros(1, 31, dtype=torch.float64)
    pose[0, :3] = torch.tensor([0.1, -0.2, 0.05])
    pose[0, 3:9] = torch.tensor([0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    pose[0, 9:] = LOWER + (UPPER - LOWER) * torch.rand(22, dtype=torch.float64, generator=generator)
    link_points = 0.02 * torch.randn(len(SHADOW.link_names), 3, dtype=torch.float64, generator=generator)

    def world(joints: torch.Tensor) -> torch.Tensor:
        return place(pose, joints[None], link_points)[0]

    expected = torch.autograd.functional.jacobian(world, pose[0, 9:])
    torch.testing.assert_close(contact_jacobian(SHADOW, pose, world(pose[0, 9:])[None])[0], expected)


def test_squeeze_pushes_touching_fingertips_in_and_leaves_the_rest(dexgraspnet_objects):
    params = SqueezeParams()
    moves = kinematic_tree(SHADOW, torch.device("cpu"), torch.float64).moves
    inward_fingertips, counted_untouched_links = [], 0
    for poses, points, normals in grasps_at(dexgraspnet_objects, 0.08):
        poses = within_limits(poses)
        contacts = find_contacts(SHADOW, poses, points, normals, params)
        squeezed = squeeze(SHADOW, poses, points, normals, params)
        assert torch.all((squeezed >= LOWER) & (squeezed <= UPPER))

        moved = place(poses, squeezed, contacts.point_in_link)
        inward = ((moved - contacts.point) * -contacts.normal).sum(-1)
        inward_fingertips.append(inward[contacts.touching & FINGERTIPS])

        # Joints that move no touching link keep their angles exactly ...
        drives_contact = (contacts.touching[:, :, None] & moves[None]).any(dim=1)  # (B, 22)
        assert torch.equal(squeezed[~drives_contact], poses[:, 9:][~drives_contact])
        # ... so every link hanging only from such joints stays exactly where it was.
        still = ~(moves[None] & drives_contact[:, None, :]).any(dim=-1)  # (B, L)
        before, after = forward_kinematics(SHADOW, poses), place(poses, squeezed, torch.zeros(len(SHADOW.link_names), 3, dtype=torch.float64))
        assert torch.equal(after[still], before.translation[still])
        counted_untouched_links += int((still & ~contacts.touching).sum())
    inward_fingertips = torch.cat(inward_fingertips)
    assert len(inward_fingertips) > 100 and counted_untouched_links > 100, "the check is not vacuous"
    assert (inward_fingertips > 0).float().mean() >= 0.9
    assert inward_fingertips.median() >= 0.5 * params.depth


def test_squeeze_clamps_out_of_limit_grasps(dexgraspnet_objects):
    poses, points, normals = next(grasps_at(dexgraspnet_objects, 0.1))
    assert ((poses[:, 9:] < LOWER) | (poses[:, 9:] > UPPER)).any(), "the sample has out-of-limit joints"
    squeezed = squeeze(SHADOW, poses, points, normals)
    assert torch.all((squeezed >= LOWER) & (squeezed <= UPPER))


def test_gradient_method_is_dexgraspnets_validator_step(dexgraspnet_objects):
    poses, points, normals = next(grasps_at(dexgraspnet_objects, 0.08))
    poses = within_limits(poses[:16])
    params = SqueezeParams(method="gradient", depth=0.001, contact_threshold=0.001, max_joint_step=np.inf)
    contacts = find_contacts(SHADOW, poses, points, normals, params)
    # DexGraspNet: loss = sum |target - p(q)|^2 over contact points, then q += 500 * (-dloss/dq).
    joints = poses[:, 9:].clone().requires_grad_()
    target = contacts.point - params.depth * contacts.normal
    loss = ((target - place(poses, joints, contacts.point_in_link)) ** 2 * contacts.touching[..., None]).sum()
    (gradient,) = torch.autograd.grad(loss, joints)
    expected = (poses[:, 9:] - 500 * gradient).clamp(LOWER, UPPER)
    torch.testing.assert_close(squeeze(SHADOW, poses, points, normals, params), expected)


def test_nothing_moves_without_contact_or_depth(dexgraspnet_objects):
    poses, points, normals = next(grasps_at(dexgraspnet_objects, 0.08))
    poses = within_limits(poses[:8])
    far_away = points + torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    assert torch.equal(squeeze(SHADOW, poses, far_away, normals), poses[:, 9:])
    assert torch.equal(squeeze(SHADOW, poses, points, normals, SqueezeParams(depth=0.0)), poses[:, 9:])


def test_params_are_frozen_and_checked():
    with pytest.raises(dataclasses.FrozenInstanceError):
        SqueezeParams().depth = 0.001
    with pytest.raises(ValueError, match="method"):
        SqueezeParams(method="newton")


def test_nearest_object_points_are_the_brute_force_nearest():
    from ugg.hand.squeeze import _nearest

    rng = np.random.default_rng(7)
    points = torch.from_numpy(rng.normal(size=(2048, 3)) * 0.05)
    queries = torch.from_numpy(rng.normal(size=(3, 500, 3)) * 0.06)
    brute = ((queries[:, :, None, :] - points[None, None]) ** 2).sum(-1).argmin(-1)
    found = _nearest(queries, points)
    assert found.shape == (3, 500) and found.dtype == torch.int64
    assert torch.equal(found, brute)
