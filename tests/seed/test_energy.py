import math

import pytest
import torch
import trimesh

from tests.seed.objects import box_object, object_from_mesh, random_hand_poses
from ugg.conventions import POSE_JOINTS, POSE_TRANSLATION
from ugg.hand.distance import hand_signed_distance, joint_limit_violation, max_penetration, pen_sum, self_penetration
from ugg.hand.geometry import contact_candidates, points_in_world
from ugg.hand.kinematics import forward_kinematics
from ugg.seed.energy import EnergyTerms, EnergyWeights, SeedEnergy, force_closure_residual
from ugg.seed.initialization import open_hand_joints
from ugg.seed.object_surface import ObjectSurface
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")


def _pose(translation=(0.0, 0.0, 0.0), **joints) -> torch.Tensor:
    """An identity-rotation hand at ``translation`` in the open pose, with ``joints`` overridden."""
    pose = torch.zeros(1, SHADOW.pose_dim)
    pose[0, POSE_TRANSLATION] = torch.tensor(translation)
    pose[0, 3], pose[0, 7] = 1.0, 1.0  # rot6d of the identity: columns x and y
    pose[0, POSE_JOINTS] = torch.as_tensor(open_hand_joints(SHADOW), dtype=torch.float32)
    for name, value in joints.items():
        pose[0, POSE_JOINTS.start + SHADOW.joint_names.index(f"robot0:{name}")] = value
    return pose


def _energy(obj) -> SeedEnergy:
    return SeedEnergy(SHADOW, ObjectSurface.of(obj), torch.as_tensor(obj.points), contact_candidates(SHADOW))


def _fingers_through_box_centre() -> torch.Tensor:
    """The open hand shifted so its middle finger's middle phalanx sits at the object origin."""
    middle = forward_kinematics(SHADOW, _pose()).translation[0, SHADOW.link_names.index("robot0:mfmiddle")]
    return _pose(tuple((-middle).tolist()))


def test_fingers_inside_the_object_give_a_large_penetration_term():
    box = box_object()
    energy = _energy(box)
    index = torch.zeros(1, 4, dtype=torch.long)
    through = _fingers_through_box_centre()
    away = through + torch.eye(SHADOW.pose_dim)[0] * 0.3
    assert max_penetration(SHADOW, through, torch.as_tensor(box.points)) > 0.005  # a failed grasp by DESIGN §4
    # Over a hundred object points a few millimetres deep: weighted, tens of energy units,
    # where an acceptable grasp has a penetration energy below one.
    assert EnergyWeights().pen * energy.terms(through, index).pen > 20
    assert energy.terms(away, index).pen == 0


def test_penetration_sum_matches_the_hand_modules_value_and_gradient():
    box = box_object()
    points = torch.as_tensor(box.points)
    pose = _fingers_through_box_centre().repeat(3, 1)
    pose[1, 0] += 0.02  # a shallower overlap
    pose[2, 0] += 0.3  # no overlap at all
    dense = pose.clone().requires_grad_(True)
    culled = pose.clone().requires_grad_(True)
    index = torch.zeros(3, 4, dtype=torch.long)
    expected, actual = pen_sum(SHADOW, dense, points), _energy(box).terms(culled, index).pen
    expected.sum().backward()
    actual.sum().backward()
    assert torch.allclose(actual, expected, rtol=1e-5, atol=1e-7) and actual[2] == 0 and actual[0] > actual[1] > 0
    assert torch.allclose(culled.grad, dense.grad, rtol=1e-4, atol=1e-6)


def test_self_penetration_term_is_zero_open_and_positive_with_crossed_fingers():
    # Index and middle finger abducted towards each other, as far as the limits allow.
    crossed = _pose(FFJ3=0.349, MFJ3=-0.349)
    pose = torch.cat([_pose(), crossed]).requires_grad_(True)
    reference = pose.detach().clone().requires_grad_(True)
    value = _energy(box_object()).terms(pose, torch.zeros(2, 4, dtype=torch.long)).spen
    expected = self_penetration(SHADOW, reference)
    value.sum().backward()
    expected.sum().backward()
    assert value[0] == 0 and value[1] > 0.01
    assert torch.allclose(value, expected.detach(), rtol=1e-6) and torch.allclose(pose.grad, reference.grad, atol=1e-6)


def _exact_terms(energy: SeedEnergy, pose: torch.Tensor, contact_index: torch.Tensor) -> EnergyTerms:
    """The energy as first written, every term from the exact, uncut functions: the forward
    kinematics of every candidate, the nearest of all object samples by brute force, and
    ``pen_sum`` and ``self_penetration`` over every point and primitive."""
    every, _ = points_in_world(forward_kinematics(SHADOW, pose), energy.candidates)
    contacts = torch.gather(every, 1, contact_index.unsqueeze(-1).expand(-1, -1, 3))
    surface = energy.surface
    with torch.no_grad():
        nearest = (contacts.unsqueeze(-2) - surface.points).square().sum(-1).argmin(dim=-1)
    normal = surface.normals[nearest]
    return EnergyTerms(
        fc=force_closure_residual(contacts, normal),
        dis=((contacts - surface.points[nearest]) * normal).sum(-1).abs().sum(-1),
        pen=pen_sum(SHADOW, pose, energy.penetration_points),
        spen=self_penetration(SHADOW, pose),
        joints=joint_limit_violation(SHADOW, pose[:, POSE_JOINTS]),
    )


@pytest.mark.parametrize(
    "obj",
    [box_object(0.06), object_from_mesh(trimesh.creation.icosphere(subdivisions=3), 0.1, "sphere"),
     object_from_mesh(trimesh.creation.annulus(0.5, 1.0, 0.6), 0.15, "ring")],
    ids=lambda obj: f"{obj.name}-{obj.scale}",
)
def test_energy_equals_the_exact_energy_on_random_poses(obj):
    energy = _energy(obj)
    pose = random_hand_poses(obj, 64, seed=int(obj.scale * 100))
    contact_index = torch.randint(energy.n_candidates, (64, 6), generator=torch.Generator().manual_seed(0))
    fast, exact = pose.clone().requires_grad_(True), pose.clone().requires_grad_(True)
    fast_terms, exact_terms = energy.terms(fast, contact_index), _exact_terms(energy, exact, contact_index)
    # The poses exercise every term: most hands penetrate the object, many themselves.
    assert (exact_terms.pen > 0).float().mean() > 0.5 and (exact_terms.spen > 0).float().mean() > 0.2
    for name, value, expected in zip(EnergyTerms._fields, fast_terms, exact_terms):
        assert torch.allclose(value, expected, rtol=1e-5, atol=1e-5), name
    weights = EnergyWeights()
    fast_terms.total(weights).sum().backward()
    exact_terms.total(weights).sum().backward()
    assert torch.allclose(fast.grad, exact.grad, rtol=1e-4, atol=1e-3)


def test_every_point_inside_a_hand_is_found():
    obj = box_object(0.1)
    energy = _energy(obj)
    pose = random_hand_poses(obj, 32, seed=5)
    placement = energy.placement(pose)
    index, found = energy.object_penetration.inside(placement.translation, placement.rotation, placement.frames, energy.prims)
    with torch.no_grad():
        inside = hand_signed_distance(SHADOW, pose, energy.penetration_points) > 0
    for hand in range(32):
        assert set(index[hand][found[hand]].tolist()) == set(torch.nonzero(inside[hand]).squeeze(1).tolist())
    assert inside.sum() > 100


def test_joint_limit_term_counts_radians_beyond_the_limits():
    box = box_object()
    name = "robot0:FFJ2"
    beyond = _pose(FFJ2=float(SHADOW.joint_upper[SHADOW.joint_names.index(name)]) + 0.2, FFJ3=-0.5)  # FFJ3 lower is -0.349
    terms = _energy(box).terms(beyond, torch.zeros(1, 4, dtype=torch.long))
    assert terms.joints.item() == pytest.approx(0.2 + (0.5 - 0.349), abs=1e-5)
    assert _energy(box).terms(_pose(), torch.zeros(1, 4, dtype=torch.long)).joints.item() == 0


def test_force_closure_residual_is_zero_for_balanced_pushes_only():
    opposite = torch.tensor([[[0.05, 0.0, 0.0], [-0.05, 0.0, 0.0]]])
    inward_normals = torch.tensor([[[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]])
    assert force_closure_residual(opposite, inward_normals).item() == pytest.approx(0.0)
    same_face = torch.tensor([[[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    assert force_closure_residual(opposite, same_face).item() == pytest.approx(4.0)
    # Opposite pushes on a lever arm balance in force but leave a torque.
    couple = torch.tensor([[[0.05, 0.03, 0.0], [-0.05, -0.03, 0.0]]])
    assert force_closure_residual(couple, inward_normals).item() == pytest.approx(2 * 0.03**2 * 2, rel=1e-4)


def test_surface_distance_is_signed_along_the_outward_normal():
    box = box_object()
    surface = ObjectSurface.of(box)
    samples, normals = surface.points[:100], surface.normals[:100]
    outside = surface.query((samples + 0.004 * normals)[None])
    inside = surface.query((samples - 0.002 * normals)[None])
    assert torch.allclose(outside.distance, torch.full((1, 100), 0.004), atol=1e-4)
    assert torch.allclose(outside.normal[0], normals, atol=1e-6)
    # Just inside, a sample of the neighbouring face can be nearer at an edge.
    assert ((inside.distance + 0.002).abs() < 1e-4).float().mean() > 0.9


@pytest.mark.parametrize("term", ["fc", "dis", "pen", "spen"])
def test_a_small_step_against_each_terms_gradient_lowers_it(term):
    box = box_object()
    energy = _energy(box)
    generator = torch.Generator().manual_seed(0)
    index = torch.randint(energy.n_candidates, (8, 4), generator=generator)
    pose = _fingers_through_box_centre().repeat(8, 1)
    pose[:, POSE_TRANSLATION] += 0.01 * torch.randn(8, 3, generator=generator)
    pose[:, POSE_JOINTS] += 0.2 * torch.randn(8, 22, generator=generator)
    pose.requires_grad_(True)
    value = getattr(energy.terms(pose, index), term)
    (gradient,) = torch.autograd.grad(value.sum(), pose)
    # Hands where the term is 0 have no gradient: they stay put (and are not checked).
    step = gradient / gradient.norm(dim=1, keepdim=True).clamp_min(1e-12)
    moved = getattr(energy.terms(pose.detach() - 1e-4 * step, index), term)
    active = value.detach() > 0
    assert active.any()
    assert (moved[active] < value.detach()[active]).float().mean() >= 0.75


def test_default_weights_are_dexgraspnets():
    assert EnergyWeights() == EnergyWeights(fc=1.0, dis=100.0, pen=100.0, spen=10.0, joints=1.0)
    assert not math.isclose(EnergyWeights().pen, 0.0)
