"""The noise schedule (Table 3) and the forward process q(x_t | x_0) with asynchronous timesteps."""

import math

import torch

from ugg.gen.config import ScheduleConfig, preset
from ugg.gen.denoiser import ANCHORS, HAND, OBJECT, Modalities
from ugg.gen.diffusion import add_noise, draw_timesteps, make_scheduler


def test_schedule_endpoints_quadratic_shape_and_alpha_bar_T():
    scheduler = make_scheduler(ScheduleConfig())
    betas = scheduler.betas.double()
    assert len(betas) == 200
    assert math.isclose(betas[0].item(), 0.001, rel_tol=1e-5) and math.isclose(betas[-1].item(), 0.02, rel_tol=1e-5)
    # "Increasing quadratically": sqrt(beta) is linear in t.
    root = betas.sqrt()
    assert torch.allclose(root[1:] - root[:-1], (root[-1] - root[0]) / 199, atol=1e-6)
    # ᾱ_T is the product of (1 - β_t), computed here independently of the scheduler.
    start, end = math.sqrt(0.001), math.sqrt(0.02)
    alpha_bar = math.prod(1 - (start + (end - start) * t / 199) ** 2 for t in range(200))
    assert math.isclose(scheduler.alphas_cumprod[-1].item(), alpha_bar, rel_tol=1e-4)
    assert 0.17 < alpha_bar < 0.19  # the paper's schedule leaves ~18 % of the signal's variance at T


def _constant(batch: int, value: float) -> Modalities:
    return Modalities(
        torch.full((batch, 4), value), torch.full((batch, 6, 2), value), torch.full((batch, 3), value), torch.full((batch, 5, 3), value)
    )


def test_q_sample_mean_and_std_at_each_modality_own_timestep():
    scheduler = make_scheduler(ScheduleConfig())
    batch = 20000
    x0 = _constant(batch, 0.7)
    t = torch.tensor([[50, 0, 200]]).expand(batch, 3)  # object at t=50, hand clean, anchors at T
    noisy, noise = add_noise(scheduler, x0, t, torch.Generator().manual_seed(0))
    for value, index in ((noisy.object_local, 49), (noisy.anchors, 199)):
        alpha_bar = scheduler.alphas_cumprod[index].item()
        assert abs(value.mean().item() - math.sqrt(alpha_bar) * 0.7) < 0.01
        assert abs(value.std().item() - math.sqrt(1 - alpha_bar)) < 0.01
    assert torch.equal(noisy.hand, x0.hand)  # t = 0 is the clean condition
    # and the noise returned is the one mixed in
    alpha_bar = scheduler.alphas_cumprod[49]
    assert torch.allclose(noisy.object_global, alpha_bar.sqrt() * x0.object_global + (1 - alpha_bar).sqrt() * noise.object_global, atol=1e-6)


def test_training_timesteps_are_independent_per_modality_and_cover_clean_and_T():
    t = draw_timesteps(50000, 200, 0.25, torch.Generator().manual_seed(1))
    assert t.min() == 0 and t.max() == 200
    for modality in (OBJECT, HAND, ANCHORS):
        assert abs((t[:, modality] == 0).float().mean().item() - 0.25) < 0.01
    noised = t[(t > 0).all(dim=1)].float()
    correlation = torch.corrcoef(noised.T)
    assert correlation.fill_diagonal_(0).abs().max() < 0.02  # asynchronous: no coupling between modalities
    assert (t[:, OBJECT] != t[:, HAND]).float().mean() > 0.9


def test_presets_keep_the_paper_schedule_and_the_paper_preset_its_sizes():
    paper = preset("paper")
    assert (paper.denoiser.width, paper.denoiser.depth) == (512, 12)
    assert (paper.object_vae.global_dim, paper.object_vae.local_features, paper.hand_vae.latent) == (128, 1, 64)
    for name in ("tiny", "cpu", "paper"):
        assert preset(name).schedule == ScheduleConfig()
