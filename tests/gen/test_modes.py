"""The three generation modes on an untrained tiny model: shapes, the fixed modality untouched, seeded."""

import pytest
import torch

from ugg.gen.config import preset
from ugg.gen.denoiser import Modalities, UViTDenoiser
from ugg.gen.diffusion import make_scheduler, sample

CONFIG = preset("tiny")
#: Fewer local latents than a catalogue's 2048 keep the tests fast; the networks take any N.
POINTS = 256


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return UViTDenoiser(CONFIG.denoiser).eval()


def _condition(batch: int) -> Modalities:
    g = torch.Generator().manual_seed(5)
    c = CONFIG
    return Modalities(
        torch.randn(batch, c.object_vae.global_dim, generator=g),
        torch.randn(batch, POINTS, c.object_vae.local_dim, generator=g),
        torch.randn(batch, c.denoiser.hand_dim, generator=g),
        torch.randn(batch, c.denoiser.anchors, 3, generator=g),
    )


@pytest.mark.parametrize(
    "mode, fixed, sampler, steps",
    [
        ("grasp", ("object_global", "object_local"), "ddpm", 200),
        ("grasp", ("object_global", "object_local"), "ddim", 10),
        ("object", ("hand",), "ddim", 10),
        ("joint", (), "ddim", 10),
    ],
)
def test_mode_shapes_fixed_modality_and_seed(model, mode, fixed, sampler, steps):
    condition = _condition(3)
    run = lambda seed: sample(  # noqa: E731
        model, make_scheduler(CONFIG.schedule, sampler), mode, condition, torch.Generator().manual_seed(seed), steps=steps
    )
    out = run(0)
    for name in Modalities._fields:
        value = getattr(out, name)
        assert value.shape == getattr(condition, name).shape and torch.isfinite(value).all()
        if name in fixed:
            assert torch.equal(value, getattr(condition, name)), name
        else:
            assert not torch.equal(value, getattr(condition, name)), name
    again, other = run(0), run(1)
    assert all(torch.equal(a, b) for a, b in zip(out, again))
    generated = [name for name in Modalities._fields if name not in fixed]
    assert all(not torch.equal(getattr(out, name), getattr(other, name)) for name in generated)


def test_denoiser_sees_each_modality_timestep(model):
    """Asynchronous timesteps: changing only t_h changes the prediction."""
    x = _condition(2)
    a = model(x, torch.tensor([[0, 10, 10], [0, 10, 10]]))
    b = model(x, torch.tensor([[0, 150, 10], [0, 150, 10]]))
    assert not torch.allclose(a.hand, b.hand)


def test_unknown_mode_and_sampler_are_refused(model):
    with pytest.raises(ValueError, match="unknown mode"):
        sample(model, make_scheduler(CONFIG.schedule), "hand", _condition(1), None)
    with pytest.raises(ValueError, match="unknown sampler"):
        make_scheduler(CONFIG.schedule, "euler")


def test_one_object_expanded_over_the_batch_samples_the_same_bytes_as_its_copies(model):
    # Grasp mode groups an expanded object's tokens once; the samples must be those of grouping every copy.
    one = _condition(1)
    expanded = one._replace(
        object_global=one.object_global.expand(4, -1),
        object_local=one.object_local.expand(4, -1, -1),
        hand=one.hand.expand(4, -1),
        anchors=one.anchors.expand(4, -1, -1),
    )
    copies = Modalities(*(value.contiguous() for value in expanded))
    assert expanded.object_local.stride(0) == 0 and copies.object_local.stride(0) != 0
    run = lambda condition: sample(  # noqa: E731
        model, make_scheduler(CONFIG.schedule, "ddim"), "grasp", condition, torch.Generator().manual_seed(2), steps=5
    )
    assert all(torch.equal(a, b) for a, b in zip(run(expanded), run(copies)))
