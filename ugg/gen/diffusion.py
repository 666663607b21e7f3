"""Unified diffusion over (object, hand, anchors): the training objective (Algorithm 1)
and the sampling procedures (Algorithms 2 and 3, DDPM; DDIM with fewer steps).

The schedule arithmetic is diffusers': ``DDPMScheduler.add_noise`` for
q(x_t | x_0) and each scheduler's ``step`` for the reverse process. This module
only decides which modality sits at which timestep. What the denoiser outputs
is the schedule's ``prediction_type`` (``ScheduleConfig``: x_0 by default, ε as
in Algorithm 1, or v); the loss compares it with that target and the
schedulers' ``step`` converts it.

Timestep scale. The model sees t in 0..T per modality, 0 meaning "clean" (a
fixed condition, the paper's t = 0) and t >= 1 the noise level of diffusers'
index t - 1 (diffusers counts 0..T-1, with index 0 already one β of noise).

Training (Algorithm 1, asynchronous): each modality of each example draws its
own t uniformly from 1..T; then, independently per modality, with probability
``clean_probability`` it is kept clean (t = 0) and its noise is not predicted.
Algorithm 1 never shows the model a clean modality, yet grasp and object
generation condition on one; UniDiffuser's sampler is in the same position,
and showing clean conditions during training is what makes the conditional
modes work at this model size (see the overfit test).

Grasp-first training (issue 29): with ``grasp_fraction`` > 0, that share of the
steps (drawn per step) trains grasp mode's condition alone: the whole batch
keeps its object clean (t_o = 0) and its hand and anchors share one t, as the
sampler meets them; the object's per-point prediction is not computed (the
upsampler is most of a unified step's cost) and carries no loss. Grasp mode
is what the pipeline samples; the other steps keep the object and joint modes.

Modes (paper Fig. 1): ``grasp`` keeps the object at t_o = 0 and generates
hand and anchors; ``object`` keeps the hand at t_h = 0 and generates the
object latent and the anchors; ``joint`` generates all three.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from ugg.errors import BadInput
from ugg.gen.config import ScheduleConfig
from ugg.gen.denoiser import ANCHORS, HAND, OBJECT, GeometryInputs, Modalities, ObjectTokens, UViTDenoiser

#: (x_t, timesteps) -> the geometry tokens' inputs (``ugg.gen.geometry.EstimateGeometry``).
Geometry = Callable[[Modalities, torch.Tensor], GeometryInputs]
#: (predicted x_0, scheduler index) -> the x_0 the step follows instead (``ugg.gen.guidance``).
Guidance = Callable[[Modalities, int], Modalities]

MODES = ("grasp", "object", "joint")
SAMPLERS = ("ddpm", "ddim")

#: Which modalities each mode generates (the others stay as given).
GENERATED: dict[str, tuple[int, ...]] = {"grasp": (HAND, ANCHORS), "object": (OBJECT, ANCHORS), "joint": (OBJECT, HAND, ANCHORS)}


def make_scheduler(schedule: ScheduleConfig, sampler: str = "ddpm"):
    """diffusers' DDPM or DDIM scheduler for ``schedule``; no clipping (latents are not in [-1, 1])."""
    from diffusers import DDIMScheduler, DDPMScheduler

    if sampler == "ddpm":
        return DDPMScheduler(**schedule.to_dict(), clip_sample=False, variance_type="fixed_small")
    if sampler == "ddim":
        return DDIMScheduler(**schedule.to_dict(), clip_sample=False, set_alpha_to_one=True)
    raise BadInput(f"unknown sampler {sampler!r}; known: {', '.join(SAMPLERS)}")


def _modality_tensors(x: Modalities, modality: int) -> tuple[torch.Tensor, ...]:
    if modality == OBJECT:
        return (x.object_global, x.object_local)
    return (x.hand,) if modality == HAND else (x.anchors,)


def _replace(x: Modalities, modality: int, values: tuple[torch.Tensor, ...]) -> Modalities:
    if modality == OBJECT:
        return x._replace(object_global=values[0], object_local=values[1])
    return x._replace(hand=values[0]) if modality == HAND else x._replace(anchors=values[0])


def _randn_like(value: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    return torch.randn(value.shape, generator=generator, dtype=value.dtype, device=value.device)


def add_noise(scheduler, x0: Modalities, timesteps: torch.Tensor, generator: torch.Generator | None) -> tuple[Modalities, Modalities]:
    """x_t and the noise ε drawn for it, for per-example, per-modality ``timesteps`` (B, 3) on the 0..T scale.

    A modality at t = 0 is returned clean (its noise entry is still drawn, so the
    random stream does not depend on which modalities are clean).
    """
    noisy, noise = x0, x0
    for modality in (OBJECT, HAND, ANCHORS):
        t = timesteps[:, modality]
        index = (t - 1).clamp(min=0)
        clean = (t == 0)
        values, noises = [], []
        for value in _modality_tensors(x0, modality):
            eps = _randn_like(value, generator)
            mixed = scheduler.add_noise(value, eps, index)
            keep = clean.reshape(-1, *([1] * (value.ndim - 1)))
            values.append(torch.where(keep, value, mixed))
            noises.append(eps)
        noisy = _replace(noisy, modality, tuple(values))
        noise = _replace(noise, modality, tuple(noises))
    return noisy, noise


def prediction_target(scheduler, x0: Modalities, noise: Modalities, timesteps: torch.Tensor) -> Modalities:
    """What the denoiser is trained to output under the scheduler's ``prediction_type``: the noise ε,
    the velocity v = √ᾱ ε − √(1−ᾱ) x_0 (diffusers' ``get_velocity``) or the clean x_0 itself."""
    kind = scheduler.config.prediction_type
    if kind == "epsilon":
        return noise
    if kind == "sample":
        return x0
    if kind != "v_prediction":
        raise BadInput(f"unknown prediction_type {kind!r}")
    target = x0
    for modality in (OBJECT, HAND, ANCHORS):
        index = (timesteps[:, modality] - 1).clamp(min=0)
        values = tuple(
            scheduler.get_velocity(value, eps, index)
            for value, eps in zip(_modality_tensors(x0, modality), _modality_tensors(noise, modality))
        )
        target = _replace(target, modality, values)
    return target


def draw_timesteps(batch: int, timesteps: int, clean_probability: float, generator: torch.Generator | None) -> torch.Tensor:
    """(B, 3) long: each modality's t uniform on 1..T, then 0 (clean) with ``clean_probability``."""
    t = torch.randint(1, timesteps + 1, (batch, 3), generator=generator)
    clean = torch.rand((batch, 3), generator=generator) < clean_probability
    return torch.where(clean, torch.zeros_like(t), t)


def draw_grasp_timesteps(batch: int, timesteps: int, generator: torch.Generator | None) -> torch.Tensor:
    """(B, 3) long at grasp mode's condition: the object clean (0), hand and anchors at one t uniform on 1..T."""
    t = torch.randint(1, timesteps + 1, (batch,), generator=generator)
    return torch.stack([torch.zeros_like(t), t, t], dim=1)


@dataclass(frozen=True)
class LossParts:
    """The objective and its per-modality parts (mean squared noise error over noised examples)."""

    total: torch.Tensor
    object_global: float
    object_local: float
    hand: float
    anchors: float


def diffusion_loss(
    model: UViTDenoiser,
    scheduler,
    x0: Modalities,
    generator: torch.Generator | None,
    clean_probability: float = 0.25,
    total_timesteps: int | None = None,
    grasp_fraction: float = 0.0,
    geometry: Geometry | None = None,
) -> LossParts:
    """Algorithm 1's loss ‖ε_ξ(x_t, t) − ε‖² with asynchronous timesteps, with the target of the
    scheduler's ``prediction_type`` in place of ε (``prediction_target``).

    Each of the four parts (object global code, object local latents, hand,
    anchors) is a mean over its entries and over the examples where that
    modality is noised, so the 8 192 local-latent floats do not drown the hand's
    73; the total is their sum. ``grasp_fraction``: the share of steps drawn at grasp
    mode's condition (module docstring; 0 draws nothing more, so earlier runs keep
    their bytes). ``geometry`` feeds a ``hand_geometry`` denoiser.
    """
    batch = x0.hand.shape[0]
    horizon = total_timesteps or model.config.timesteps
    grasp_step = grasp_fraction > 0 and float(torch.rand((), generator=generator)) < grasp_fraction
    if grasp_step:
        timesteps = draw_grasp_timesteps(batch, horizon, generator)
    else:
        timesteps = draw_timesteps(batch, horizon, clean_probability, generator)
    noisy, noise = add_noise(scheduler, x0, timesteps, generator)
    target = prediction_target(scheduler, x0, noise, timesteps)
    predicted = model(noisy, timesteps, predict_object=not grasp_step,
                      geometry=geometry(noisy, timesteps) if geometry is not None else None)
    parts = {}
    for name, modality in (("object_global", OBJECT), ("object_local", OBJECT), ("hand", HAND), ("anchors", ANCHORS)):
        error = (getattr(predicted, name) - getattr(target, name)).square().flatten(1).mean(dim=1)
        weight = (timesteps[:, modality] > 0).to(error.dtype)
        parts[name] = (error * weight).sum() / weight.sum().clamp(min=1)
    total = sum(parts.values())
    return LossParts(total, *(float(parts[name].detach()) for name in ("object_global", "object_local", "hand", "anchors")))


def _noise_like(shapes: Modalities, generator: torch.Generator | None) -> Modalities:
    return Modalities(*(_randn_like(value, generator) for value in shapes))


def _fixed_object_tokens(model: UViTDenoiser, object_local: torch.Tensor) -> ObjectTokens:
    """The object tokens of a fixed object, grouped once for a batch that repeats one object.

    Grasp mode conditions a whole batch on one object by expanding its latents
    (batch stride 0: every row is the same memory); grouping that row alone
    and expanding the tokens gives the same numbers as grouping every copy
    (the tokeniser treats rows independently) at 1/B of the cost.
    """
    if object_local.shape[0] > 1 and object_local.stride(0) == 0:
        one = model.object_tokens(object_local[:1])
        return ObjectTokens(*(value.expand(object_local.shape[0], *value.shape[1:]) for value in one))
    return model.object_tokens(object_local)


@torch.no_grad()
def sample(
    model: UViTDenoiser,
    scheduler,
    mode: str,
    condition: Modalities,
    generator: torch.Generator | None,
    steps: int | None = None,
    eta: float = 0.0,
    progress: Callable[[int], None] | None = None,
    geometry: Geometry | None = None,
    guidance: Guidance | None = None,
) -> Modalities:
    """Run the reverse process for ``mode`` and return the clean modalities (B, ...).

    ``condition`` gives every modality's shape and, for the ones the mode keeps
    fixed, their clean values (the others are ignored and replaced by noise
    drawn from ``generator``). ``steps`` defaults to T for DDPM (Algorithms 2-3
    exactly) and must be given for DDIM; ``eta`` is DDIM's η (0: deterministic
    from x_T). The fixed modalities come back bit for bit as given. ``geometry`` feeds a
    ``hand_geometry`` denoiser; ``guidance`` (a model that predicts x_0 only) replaces each
    step's predicted x_0 by a guided one before the scheduler steps towards it.
    """
    if guidance is not None and scheduler.config.prediction_type != "sample":
        raise BadInput("guidance edits the predicted x_0: it needs a model with prediction_type 'sample'")
    if mode not in MODES:
        raise BadInput(f"unknown mode {mode!r}; known: {', '.join(MODES)}")
    generated = GENERATED[mode]
    total_steps = model.config.timesteps
    scheduler.set_timesteps(steps or total_steps)
    noise = _noise_like(condition, generator)
    x = condition
    for modality in generated:
        x = _replace(x, modality, _modality_tensors(noise, modality))
    object_fixed = OBJECT not in generated
    object_tokens = _fixed_object_tokens(model, condition.object_local) if object_fixed else None
    batch = condition.hand.shape[0]
    is_ddim = type(scheduler).__name__ == "DDIMScheduler"
    for count, index in enumerate(scheduler.timesteps):
        t = torch.zeros(batch, 3, dtype=torch.long)
        for modality in generated:
            t[:, modality] = int(index) + 1
        predicted = model(x, t, object_tokens=object_tokens, predict_object=not object_fixed,
                          geometry=geometry(x, t) if geometry is not None else None)
        if guidance is not None:
            with torch.enable_grad():
                predicted = guidance(predicted, int(index))
        for modality in generated:
            stepped = []
            for value, eps in zip(_modality_tensors(x, modality), _modality_tensors(predicted, modality)):
                extra = {"eta": eta} if is_ddim else {}
                stepped.append(scheduler.step(eps, index, value, generator=generator, **extra).prev_sample)
            x = _replace(x, modality, tuple(stepped))
        if progress is not None:
            progress(count)
    return x
