"""Issue 29's generator design: per-dimension latent statistics, the joints as the hand code, the keypoint
geometry the denoiser sees (the discriminator's features), grasp-first steps and guided sampling."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from tests.gen.fixtures import box_with_grasps, train_joints_generator
from ugg.gen.codec import LatentCodec, LatentScales, LatentStatistics
from ugg.gen.config import preset
from ugg.gen.denoiser import ANCHORS, HAND, OBJECT, Modalities, UViTDenoiser
from ugg.gen.diffusion import diffusion_loss, make_scheduler
from ugg.gen.geometry import EstimateGeometry
from ugg.models.grasp_features import keypoint_features
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

FAST = dict(preset="tiny-v2", learning_rate=1e-3, min_learning_rate=1e-5, log_every=5, checkpoint_every=10)


@pytest.fixture(scope="module")
def data():
    obj, poses, anchors = box_with_grasps(8)
    obj = dataclasses.replace(obj, points=obj.points[:256].copy(), normals=obj.normals[:256].copy())
    return obj, poses, anchors


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    return train_joints_generator(*data, tmp_path_factory.mktemp("v2"), object_steps=10, diffusion_steps=10, **FAST)


def _codec() -> LatentCodec:
    config = preset("tiny-v2")
    return LatentCodec(SHADOW, None, config.object_vae)


def test_per_dimension_statistics_give_zero_mean_and_unit_std_on_the_data_they_were_measured_on():
    generator = torch.Generator().manual_seed(0)
    # Parts whose dimensions differ in mean and spread by orders of magnitude, as the review measured.
    shift = torch.linspace(-3, 3, 16)
    spread = torch.logspace(-2, 1, 16)
    raw = Modalities(torch.randn(500, 16, generator=generator) * spread + shift,
                     torch.randn(500, 32, 4, generator=generator) * torch.tensor([1.0, 2.0, 3.0, 0.05]) + 1,
                     torch.randn(500, 31, generator=generator) * 0.1 + 0.5,
                     torch.randn(500, 5, 3, generator=generator) * 0.2)
    statistics = LatentStatistics.measure(raw, 22, per_dimension=True)
    for part in ("object_global", "object_local", "hand", "anchors"):
        value = statistics[part].standardize(getattr(raw, part)).double()
        flat = value.reshape(-1, value.shape[-1])
        torch.testing.assert_close(flat.mean(dim=0), torch.zeros(flat.shape[1], dtype=torch.float64), atol=1e-5, rtol=0)
        torch.testing.assert_close(flat.std(dim=0), torch.ones(flat.shape[1], dtype=torch.float64), atol=1e-4, rtol=0)
        torch.testing.assert_close(statistics[part].restore(statistics[part].standardize(getattr(raw, part))),
                                   getattr(raw, part), atol=1e-5, rtol=0)
    # Pooled, as every checkpoint before: the spread between dimensions' means swamps the narrow
    # dimensions, which then vary by a few hundredths across rows: nearly constants to the denoiser.
    pooled = LatentStatistics.measure(raw, 22, per_dimension=False)
    assert pooled["object_global"].standardize(raw.object_global).std(dim=0).min() < 0.01


def test_pooled_statistics_are_the_old_divisors_exactly():
    scales = LatentScales(2.0, 3.0, 0.5, 0.25, 0.125, 4.0)
    codec = LatentCodec(SHADOW, preset("tiny").hand_vae, preset("tiny").object_vae)
    statistics = LatentStatistics.from_scales(scales, codec.dims(), codec.hand_code)
    value = torch.randn(3, codec.dims()["hand"])
    expected = value / torch.tensor([0.5] * 64 + [0.25] * 6 + [0.125] * 3)
    assert torch.equal(statistics["hand"].standardize(value), expected)


def test_the_denoisers_geometry_is_the_discriminators_keypoint_features_of_the_clean_grasp(data):
    import ugg.disc.model

    obj, poses, _ = data
    # One implementation: the discriminator's tokens are made by the very function the denoiser's are.
    assert ugg.disc.model.keypoint_features is keypoint_features
    codec = _codec()
    points = torch.as_tensor(obj.points)[None].expand(len(poses), -1, -1)
    raw = codec.raw_modalities(points, torch.as_tensor(poses), torch.zeros(len(poses), 5, 3))
    codec.statistics = LatentStatistics.measure(raw, codec.hand_code, per_dimension=True)
    x = codec.standardize(raw)
    geometry = EstimateGeometry(codec, make_scheduler(preset("tiny-v2").schedule))(x, torch.zeros(len(poses), 3, dtype=torch.long))
    # At t = 0 the estimate is the grasp itself: the same features as the discriminator computes for it.
    expected = keypoint_features(codec.object_points_of(x.object_local), codec.decode_hand(x.hand), hand=SHADOW, nearest=True,
                                 position_scale_m=0.3, local_scale_m=0.02)
    torch.testing.assert_close(geometry.keypoints, expected, atol=1e-5, rtol=0)
    torch.testing.assert_close(codec.decode_hand(x.hand), torch.as_tensor(poses), atol=1e-5, rtol=0)
    # At t = T of a zero-terminal-SNR schedule nothing of the grasp is left: every row has the mean hand.
    at_end = EstimateGeometry(codec, make_scheduler(preset("tiny-v2").schedule))(x, torch.full((len(poses), 3), 200))
    assert torch.allclose(at_end.keypoints, at_end.keypoints[:1].expand_as(at_end.keypoints), atol=1e-3)


def test_a_grasp_step_keeps_the_object_clean_and_a_zero_fraction_draws_nothing_more(data):
    obj, poses, anchors = data
    codec = _codec()
    config = preset("tiny-v2")
    points = torch.as_tensor(obj.points)[None].expand(len(poses), -1, -1)
    x0 = codec.encode(points, torch.as_tensor(poses), torch.as_tensor(anchors))
    model = UViTDenoiser(config.denoiser, SHADOW)
    scheduler = make_scheduler(config.schedule)
    geometry = EstimateGeometry(codec, scheduler)
    seen = []
    forward = model.forward

    def spy(x, timesteps, **kwargs):
        seen.append((timesteps.clone(), kwargs["predict_object"]))
        return forward(x, timesteps, **kwargs)

    model.forward = spy
    parts = diffusion_loss(model, scheduler, x0, torch.Generator().manual_seed(1), grasp_fraction=1.0, geometry=geometry)
    timesteps, predict_object = seen[-1]
    assert not predict_object and parts.object_global == 0 and parts.object_local == 0 and parts.hand > 0
    assert torch.all(timesteps[:, OBJECT] == 0) and torch.equal(timesteps[:, HAND], timesteps[:, ANCHORS])
    assert torch.all(timesteps[:, HAND] >= 1)
    a = diffusion_loss(model, scheduler, x0, torch.Generator().manual_seed(2), geometry=geometry)
    b = diffusion_loss(model, scheduler, x0, torch.Generator().manual_seed(2), grasp_fraction=0.0, geometry=geometry)
    assert float(a.total.detach()) == float(b.total.detach()) and seen[-1][1]


def test_a_joints_generator_trains_without_a_hand_vae_and_samples_every_mode(trained, data):
    from ugg.gen.generator import UGGGenerator
    from ugg.models.checkpoint import load_checkpoint

    obj, poses, _ = data
    tensors, document = load_checkpoint(trained, "ugg-generator")
    assert not any(name.startswith("hand_vae.") for name in tensors)
    assert document["config"]["hand_representation"] == "joints" and "latent_statistics" in document["config"]
    generator = UGGGenerator(trained, tta_steps=2, batch_size=4)
    candidates = generator.sample(obj, 5, seed=0)
    assert candidates.hand_poses.shape == (5, 31) and np.isfinite(candidates.hand_poses).all()
    points, _ = generator.objects(torch.as_tensor(poses[:2]), torch.Generator().manual_seed(0))
    assert points.shape[0] == 2 and torch.isfinite(points).all()


def test_energy_guidance_lowers_the_energy_of_the_same_draws(trained, data):
    from ugg.gen.generator import UGGGenerator
    from ugg.gen.guidance import EnergyGuidance

    obj, _, _ = data
    points = torch.as_tensor(obj.points)
    energies = {}
    for name, overrides in (("none", {}), ("zero", {"guide": "energy", "guide_scale": 0.0}),
                            ("guided", {"guide": "energy", "guide_scale": 0.01})):
        generator = UGGGenerator(trained, tta_steps=0, batch_size=16, **overrides)
        poses, anchors = generator.grasps(points, torch.Generator().manual_seed(3), 16, tta=False)
        codec = generator.model.codec
        energy = EnergyGuidance(codec, points, generator.params.tta(), 0.0).energy(codec.encode_hand(poses),
                                                                                   codec.encode_anchors(anchors))
        energies[name] = (poses, float(energy.mean()))
    assert torch.equal(energies["none"][0], energies["zero"][0])
    assert energies["guided"][1] < 0.95 * energies["none"][1], energies


def test_discriminator_guidance_raises_the_shipped_discriminators_success_probability_of_the_same_draws(trained, data):
    from ugg.disc.model import load_discriminator
    from ugg.disc.shipped import SHIPPED_DISCRIMINATOR
    from ugg.gen.generator import UGGGenerator

    obj, _, _ = data
    points, normals = torch.as_tensor(obj.points), torch.as_tensor(obj.normals)
    disc, document = load_discriminator(SHIPPED_DISCRIMINATOR)
    probability = {}
    for name, overrides in (("none", {}), ("disc", {"guide": "disc", "guide_scale": 0.01})):
        generator = UGGGenerator(trained, tta_steps=0, batch_size=16, **overrides)
        poses, anchors = generator.grasps(points, torch.Generator().manual_seed(3), 16, tta=False, normals=normals)
        with torch.no_grad():
            probability[name] = float(disc.success_probability(points[None].expand(16, -1, -1), poses, anchors,
                                                               normals=normals[None].expand(16, -1, -1)).mean())
    assert generator.params.guide_disc == document["weights_sha256"]
    assert probability["disc"] > 1.15 * probability["none"], probability
    with pytest.raises(ValueError, match="cannot be overridden"):
        UGGGenerator(trained, guide="disc", guide_disc="0" * 64)
