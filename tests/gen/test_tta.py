"""Test-time adaptation: on perturbed grasps, penetration and anchor distance both drop, joints stay in
limits; its culled terms are the exact ones, in value and gradient, on random, generated and deep poses."""

import functools

import numpy as np
import pytest
import torch

from tests.gen.fixtures import touching_grasps
from tests.seed.objects import box_object, random_hand_poses
from ugg.conventions import POSE_JOINTS, POSE_TRANSLATION
from ugg.gen.tta import TTALoss, TTAParams, TTATerms, adapt, exact_tta_terms, tta_terms
from ugg.hand.distance import anchor_distance, pen_sum
from ugg.seed.anchors import contact_anchors
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")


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
    before_pen = pen_sum(SHADOW, pose, points)
    before_gap = anchor_distance(SHADOW, pose, anchors).sum(-1)
    assert (before_pen > 0).sum() >= 4  # the perturbation really penetrates
    adapted = adapt(SHADOW, pose, points, anchors, TTAParams())
    after_pen = pen_sum(SHADOW, adapted, points)
    after_gap = anchor_distance(SHADOW, adapted, anchors).sum(-1)
    assert after_pen.mean() < 0.5 * before_pen.mean()
    assert after_gap.mean() < 0.8 * before_gap.mean()
    joints = adapted[:, POSE_JOINTS].double().numpy()
    assert (joints >= SHADOW.joint_lower - 1e-6).all() and (joints <= SHADOW.joint_upper + 1e-6).all()
    total_before = tta_terms(SHADOW, pose, points, anchors).total(TTAParams())
    total_after = tta_terms(SHADOW, adapted, points, anchors).total(TTAParams())
    # The summed loss falls; a hand that started clear of the box may end a little worse (one of these 8 does).
    assert total_after.sum() < 0.5 * total_before.sum()


def test_tta_is_deterministic_and_zero_steps_only_projects():
    points, pose, anchors = _perturbed()
    params = TTAParams(steps=5)
    assert torch.equal(adapt(SHADOW, pose, points, anchors, params), adapt(SHADOW, pose, points, anchors, params))
    projected = adapt(SHADOW, pose, points, anchors, TTAParams(steps=0))
    # only float rounding of the normalisation round trip (/ 0.3 m, * 0.3 m; the limits' affine map)
    assert torch.allclose(projected[:, POSE_TRANSLATION], pose[:, POSE_TRANSLATION], rtol=0, atol=1e-7)
    assert torch.allclose(projected[:, POSE_JOINTS], torch.clamp(pose[:, POSE_JOINTS], torch.tensor(SHADOW.joint_lower, dtype=torch.float32), torch.tensor(SHADOW.joint_upper, dtype=torch.float32)), rtol=0, atol=1e-6)


@functools.cache
def _generated(count: int = 24):
    """(object points, poses, anchors): the shipped generator's grasp-mode samples (DDIM, 10
    steps, no TTA) of a box, with their generated anchors; read-only, share with .clone()."""
    from ugg.generators import make_generator

    generator = make_generator(f"ugg:,steps=10,tta_steps=0,batch_size={count}")
    points = torch.as_tensor(box_object(0.08).points)
    poses, anchors = generator.grasps(points, torch.Generator().manual_seed(0), count, tta=False)
    return points, poses, anchors


def _pose_set(kind: str):
    """(object points (N, 3), poses (B, 31), anchors (B, 5, 3)), float32, for one kind of pose."""
    if kind == "generated":
        return _generated()
    if kind == "generated-deep":  # the samples with the palm pulled halfway to the box centre
        points, poses, anchors = _generated()
        deep = poses.clone()
        deep[:, POSE_TRANSLATION] *= 0.5
        return points, deep, anchors
    obj = box_object(0.06)
    points, poses = torch.as_tensor(obj.points), random_hand_poses(obj, 32, seed=6)
    anchors = contact_anchors(SHADOW, poses, points, 0.005, np.random.default_rng(0))
    return points, poses, torch.as_tensor(anchors)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["float32", "float64"])
@pytest.mark.parametrize("kind", ["random", "generated", "generated-deep"])
def test_culled_terms_equal_the_exact_terms_in_value_and_gradient(kind, dtype):
    points, poses, anchors = (value.to(dtype) for value in _pose_set(kind))
    culled, exact = poses.clone().requires_grad_(True), poses.clone().requires_grad_(True)
    culled_terms, exact_terms = TTALoss(SHADOW, points).terms(culled, anchors), exact_tta_terms(SHADOW, exact, points, anchors)
    # The poses exercise the terms: hands in the object, hands in themselves, anchors off the surface.
    assert (exact_terms.pen > 0).float().mean() > {"random": 0.6, "generated": 0.1, "generated-deep": 0.8}[kind]
    assert (exact_terms.spen > 0).any() and (exact_terms.cont > 0).all()
    if kind == "generated-deep":
        assert exact_terms.pen.median() > 0.1  # tens of points centimetres deep, summed
    # Only the order of additions differs: float32 rounding, and next to nothing in float64.
    tolerance = dict(rtol=1e-5, atol=1e-5) if dtype == torch.float32 else dict(rtol=1e-10, atol=1e-12)
    for name, value, expected in zip(TTATerms._fields, culled_terms, exact_terms):
        assert torch.allclose(value, expected, **tolerance), name
        (gradient,) = torch.autograd.grad(value.sum(), culled, retain_graph=True)
        (expected_gradient,) = torch.autograd.grad(expected.sum(), exact, retain_graph=True)
        assert torch.allclose(gradient, expected_gradient, **tolerance), name
    params = TTAParams()
    assert torch.allclose(culled_terms.total(params), exact_terms.total(params), rtol=1e-5, atol=1e-5)
    assert torch.allclose(tta_terms(SHADOW, poses, points, anchors).total(params), exact_terms.total(params).detach(), rtol=1e-5, atol=1e-5)


def test_adapting_generated_grasps_is_deterministic_and_lowers_the_exact_loss():
    points, poses, anchors = _generated()
    params = TTAParams(steps=30)
    first, second = adapt(SHADOW, poses, points, anchors, params), adapt(SHADOW, poses.clone(), points.clone(), anchors.clone(), params)
    assert torch.equal(first, second)
    before = exact_tta_terms(SHADOW, poses, points, anchors).total(params)
    after = exact_tta_terms(SHADOW, first, points, anchors).total(params)
    assert after.sum() < before.sum()


def test_the_loss_weights_are_generator_params():
    """The weights change the output, so a spec sets them and the identity (grasp ids, manifests) records them."""
    from ugg.generators import describe_generator, make_generator

    from ugg.gen.generator import DEFAULT_TTA

    assert make_generator("ugg").params.tta() == DEFAULT_TTA
    tuned = make_generator("ugg:,tta_pen=20,tta_cont=5,tta_spen=0.1,tta_joint=0.5").params.tta()
    assert (tuned.pen, tuned.cont, tuned.spen, tuned.joint) == (20.0, 5.0, 0.1, 0.5)
    assert tuned.steps == DEFAULT_TTA.steps and tuned.learning_rate == DEFAULT_TTA.learning_rate
    assert describe_generator("ugg:,tta_pen=20").params_json != describe_generator("ugg").params_json
    with pytest.raises(ValueError, match="invalid ugg params"):
        make_generator("ugg:,tta_cont=-1")


def test_a_term_weighted_zero_is_skipped_and_the_adapted_poses_are_the_same_bytes(monkeypatch):
    from ugg.gen.normalization import normalize_pose, pose_from_normalized
    from ugg.seed.optimizer import descend
    from ugg.seed.proximity import HandSelfPenetration

    points, pose, anchors = _perturbed()
    params = TTAParams(steps=5, spen=0.0, joint=0.0)
    loss = TTALoss(SHADOW, points)
    # The loss with every term computed, each weighted as params says: what adapt skipping them must equal.
    full, _ = descend(lambda p, a: loss.terms(p, a).total(params), pose, anchors, params.steps, params.learning_rate)
    assert torch.equal(adapt(SHADOW, pose, points, anchors, params), pose_from_normalized(SHADOW, *normalize_pose(SHADOW, full)))
    skipped = loss.terms(pose, anchors, frozenset({"spen", "joint"}))
    assert not skipped.spen.any() and not skipped.joint.any() and skipped.pen.any()

    def not_skipped(*args, **kwargs):
        raise AssertionError("adapt computed a term weighted 0")

    monkeypatch.setattr(HandSelfPenetration, "depth_sum", not_skipped)
    adapt(SHADOW, pose, points, anchors, params)  # computes no self-penetration
    with pytest.raises(AssertionError, match="weighted 0"):
        adapt(SHADOW, pose, points, anchors, TTAParams(steps=1))


def test_tta_pulls_to_anchors_moved_onto_the_mesh_or_to_the_generated_ones(monkeypatch):
    """``tta_anchors=mesh`` (the default) adapts towards the generated anchors' closest points on the
    object's mesh and reports those; ``generated`` adapts towards, and reports, the anchors as decoded."""
    import trimesh

    import ugg.gen.generator as generator_module
    from ugg.generators import make_generator

    obj = box_object(0.08)
    points = torch.as_tensor(obj.points)
    mesh = trimesh.Trimesh(obj.vertices, obj.faces, process=False)
    raw = make_generator("ugg:,steps=5,tta_steps=0,batch_size=4").grasps(points, torch.Generator().manual_seed(1), 4)[1]
    off_surface = np.abs(trimesh.proximity.signed_distance(mesh, raw.reshape(-1, 3).double().numpy()))
    assert off_surface.max() > 1e-3  # the decoded anchors are off the surface: the test can tell the two apart

    seen = []

    def recording_adapt(hand, pose, object_points, anchors, params, normals=None, generator=None):
        seen.append(anchors.clone())
        return pose

    for choice in ("mesh", "generated"):
        gen = make_generator(f"ugg:,steps=5,tta_steps=2,batch_size=4,tta_anchors={choice},tta_objective=anchors,"
                             "tta_contacts=anchors,tta_restarts=1")
        with monkeypatch.context() as patch:
            patch.setattr(generator_module, "adapt", recording_adapt)
            _, reported = gen.grasps(points, torch.Generator().manual_seed(1), 4, mesh=(obj.vertices, obj.faces))
        assert torch.equal(seen[-1], reported)
        if choice == "generated":
            assert torch.equal(reported, raw)
        else:
            distance = np.abs(trimesh.proximity.signed_distance(mesh, reported.reshape(-1, 3).double().numpy()))
            assert distance.max() < 1e-6
            assert torch.linalg.norm(reported - raw, dim=-1).max() <= torch.as_tensor(off_surface).max() + 1e-6
    with pytest.raises(ValueError, match="mesh"):
        make_generator("ugg:,steps=5,tta_steps=2,batch_size=4").grasps(points, torch.Generator().manual_seed(1), 4)
    with pytest.raises(ValueError, match="tta_anchors"):
        make_generator("ugg:,tta_anchors=nearest")
    # Random contacts (ugg-v4's default): TTA chose its own contacts, so the anchors reported are the
    # seed's of the adapted hand, catalogue points, not the generated ones.
    _, reported = make_generator("ugg:,steps=5,tta_steps=2,batch_size=4").grasps(
        points, torch.Generator().manual_seed(1), 4, mesh=(obj.vertices, obj.faces), normals=torch.as_tensor(obj.normals))
    on_cloud = (reported.reshape(-1, 1, 3) - points[None]).norm(dim=-1).min(dim=1).values
    assert on_cloud.max() == 0 and not torch.equal(reported, raw)


def test_a_joint_step_of_one_is_the_single_step_size_and_a_larger_one_moves_the_joints_further():
    import dataclasses

    from tests.gen.fixtures import touching_grasps
    from ugg.conventions import POSE_JOINTS
    from ugg.gen.tta import TTAParams, adapt

    points, pose, anchors = touching_grasps(4)
    base = TTAParams(steps=5)
    single = adapt(SHADOW, pose, points, anchors, base)
    assert torch.equal(adapt(SHADOW, pose, points, anchors, dataclasses.replace(base, joint_step=1.0)), single)
    further = adapt(SHADOW, pose, points, anchors, dataclasses.replace(base, joint_step=4.0))
    moved = lambda adapted: (adapted[:, POSE_JOINTS] - pose[:, POSE_JOINTS]).abs().mean()  # noqa: E731
    assert moved(further) > 2 * moved(single)


def _box_grasps_with_normals():
    from tests.gen.fixtures import box_with_grasps

    obj, poses, anchors = box_with_grasps(8, seed=5)
    return (torch.tensor(obj.points), torch.tensor(obj.normals), torch.as_tensor(poses),
            torch.as_tensor(anchors, dtype=torch.float32))


def test_dexgraspnet_objective_lowers_the_seed_energy_within_joint_limits():
    from ugg.gen.tta import dexgraspnet_contacts
    from ugg.hand.geometry import contact_candidates
    from ugg.seed.energy import SeedEnergy
    from ugg.seed.object_surface import ObjectSurface
    from ugg.seed.params import EnergyWeights

    points, normals, pose, anchors = _box_grasps_with_normals()
    params = TTAParams(objective="dexgraspnet", steps=60)
    adapted = adapt(SHADOW, pose, points, anchors, params, normals=normals)
    energy = SeedEnergy(SHADOW, ObjectSurface(points, normals), points, contact_candidates(SHADOW))
    contacts = dexgraspnet_contacts(energy, pose, anchors)
    before = energy.terms(pose, contacts).total(EnergyWeights())
    after = energy.terms(adapted, contacts).total(EnergyWeights())
    assert after.mean() < 0.5 * before.mean()
    joints = adapted[:, POSE_JOINTS].double().numpy()
    assert (joints >= SHADOW.joint_lower - 1e-6).all() and (joints <= SHADOW.joint_upper + 1e-6).all()
    # The paper's objective from the same starts descends another loss: the two must differ.
    assert not torch.allclose(adapted, adapt(SHADOW, pose, points, anchors, TTAParams(steps=60)))


def test_dexgraspnet_contacts_are_the_candidates_the_anchors_sit_on():
    from ugg.gen.tta import dexgraspnet_contacts
    from ugg.hand.geometry import contact_candidates
    from ugg.seed.energy import SeedEnergy
    from ugg.seed.object_surface import ObjectSurface

    points, normals, pose, _ = _box_grasps_with_normals()
    energy = SeedEnergy(SHADOW, ObjectSurface(points, normals), points, contact_candidates(SHADOW))
    chosen = torch.randint(energy.n_candidates, (len(pose), 5), generator=torch.Generator().manual_seed(0))
    on_candidates = energy.contact_points(energy.placement(pose), chosen).detach()
    assert torch.equal(dexgraspnet_contacts(energy, pose, on_candidates), chosen)


def test_dexgraspnet_objective_needs_normals_and_unknown_objectives_are_refused():
    points, _, pose, anchors = _box_grasps_with_normals()
    with pytest.raises(ValueError, match="normals"):
        adapt(SHADOW, pose, points, anchors, TTAParams(objective="dexgraspnet", steps=2))
    with pytest.raises(ValueError, match="objective must be one of anchors, dexgraspnet"):
        TTAParams(objective="closure")


def test_pulled_back_hands_move_along_their_approach_and_open():
    from ugg.gen.tta import pulled_back
    from ugg.seed.initialization import open_hand_joints

    points, _, pose, _ = _box_grasps_with_normals()  # palms facing the box from outside
    moved = pulled_back(SHADOW, pose, 0.03, 1.0)
    step = (moved - pose)[:, POSE_TRANSLATION]
    assert torch.allclose(step.norm(dim=-1), torch.full((len(pose),), 0.03), atol=1e-6)
    # Backwards: away from the box the palm faces, so every wrist ends farther from its centre.
    assert (moved[:, POSE_TRANSLATION].norm(dim=-1) > pose[:, POSE_TRANSLATION].norm(dim=-1)).all()
    assert torch.allclose(moved[:, POSE_JOINTS], torch.tensor(open_hand_joints(SHADOW), dtype=torch.float32).expand(len(pose), -1))
    half = pulled_back(SHADOW, pose, 0.0, 0.5)
    assert torch.equal(half[:, POSE_TRANSLATION], pose[:, POSE_TRANSLATION])
    assert torch.allclose(half[:, POSE_JOINTS], 0.5 * (pose[:, POSE_JOINTS] + moved[:, POSE_JOINTS]), atol=1e-6)


def test_random_contacts_follow_the_stream_and_restarts_never_end_higher():
    from ugg.hand.geometry import contact_candidates
    from ugg.seed.energy import SeedEnergy
    from ugg.seed.object_surface import ObjectSurface
    from ugg.seed.params import EnergyWeights

    points, normals, pose, anchors = _box_grasps_with_normals()
    one = TTAParams(objective="dexgraspnet", contacts="random", steps=20, retreat_m=0.02, open_hand=1.0)
    def run(params, seed):
        return adapt(SHADOW, pose, points, anchors, params, normals=normals, generator=torch.Generator().manual_seed(seed))
    assert torch.equal(run(one, 4), run(one, 4))
    assert not torch.equal(run(one, 4), run(one, 5))  # the contacts are the stream's
    with pytest.raises(ValueError, match="pass a generator"):
        adapt(SHADOW, pose, points, anchors, one, normals=normals)
    # Restarts: run k draws the stream's k-th contacts; the first run is the one-restart run, and the
    # kept result has the lowest final energy of the three, so no more than that run's.
    energy = SeedEnergy(SHADOW, ObjectSurface(points, normals), points, contact_candidates(SHADOW))
    stream = torch.Generator().manual_seed(4)
    draws = [torch.randint(energy.n_candidates, (len(pose), 6), generator=stream) for _ in range(3)]
    single = run(one, 4)
    three = run(TTAParams(objective="dexgraspnet", contacts="random", steps=20, retreat_m=0.02, open_hand=1.0,
                          restarts=3), 4)
    weights = EnergyWeights()
    kept = torch.stack([energy.terms(three, d).total(weights) for d in draws]).min(dim=0).values
    assert (kept <= energy.terms(single, draws[0]).total(weights) * (1 + 1e-4) + 1e-6).all()
    assert not torch.equal(three, single)  # some hand kept another run
    with pytest.raises(ValueError, match="anchors objective"):
        TTAParams(contacts="random")
