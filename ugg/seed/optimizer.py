"""DexGraspNet's annealing optimizer: RMSProp proposals accepted by a Metropolis test.

Each step proposes, for every hand, an RMSProp step on the pose and a random
re-draw of each contact index with probability ``switch_probability``; the
proposal is accepted with probability ``min(1, exp((E - E') / T))``, with the
temperature ``T`` and the step size decaying geometrically. One deliberate
difference from DexGraspNet: the RMSProp second moment is kept per hand, not
averaged over the batch, so a hand's trajectory does not depend on which other
hands share its batch.

All randomness comes from the ``torch.Generator`` passed in; no global RNG.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

#: E(pose (B, 31), contact_index (B, K)) -> energy (B,), differentiable in pose.
EnergyFunction = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]

#: Keeps the RMSProp division finite for a coordinate whose gradient is still 0.
_RMS_FLOOR = 1e-6


@dataclass(frozen=True)
class AnnealingSchedule:
    """Step size and temperature schedules, shaped as DexGraspNet's for a run of any length.

    Over a run of T steps the step size is multiplied by ``decay`` at
    ``step_size_decays`` evenly spaced steps and the temperature at
    ``temperature_decays``: at step t, ``step_size * decay ** (t * step_size_decays // T)``
    and ``starting_temperature * decay ** (t * temperature_decays // T)``.
    DexGraspNet decays every 50 and every 30 of its 6000 steps (120 and 200
    times); keeping the counts keeps its end points (temperature 6e-4) in a
    run short enough for a CPU. ``step_size`` is twice DexGraspNet's 0.005,
    measured better at 300 and 600 steps (benchmarks/README.md).
    ``rmsprop_mu`` is the weight of the newest squared gradient.
    """

    step_size: float = 0.01
    step_size_decays: int = 120
    starting_temperature: float = 18.0
    temperature_decays: int = 200
    decay: float = 0.95
    switch_probability: float = 0.5
    rmsprop_mu: float = 0.98


@dataclass
class AnnealingResult:
    """The final state: poses (B, 31), contact indices (B, K), energies (B,), acceptance rate."""

    pose: torch.Tensor
    contact_index: torch.Tensor
    energy: torch.Tensor
    acceptance: float


def _energy_and_gradient(energy: EnergyFunction, pose: torch.Tensor, contact_index: torch.Tensor):
    pose = pose.detach().requires_grad_(True)
    value = energy(pose, contact_index)
    (gradient,) = torch.autograd.grad(value.sum(), pose)
    return value.detach(), gradient


def anneal(
    energy: EnergyFunction,
    pose: torch.Tensor,
    contact_index: torch.Tensor,
    n_candidates: int,
    iterations: int,
    schedule: AnnealingSchedule,
    generator: torch.Generator,
) -> AnnealingResult:
    """Run ``iterations`` annealing steps from ``pose``/``contact_index``; contact indices are
    re-drawn uniformly from ``range(n_candidates)``."""
    current, gradient = _energy_and_gradient(energy, pose, contact_index)
    pose = pose.detach()
    second_moment = torch.zeros_like(pose)
    accepted = 0
    for step in range(iterations):
        step_size = schedule.step_size * schedule.decay ** (step * schedule.step_size_decays // iterations)
        temperature = schedule.starting_temperature * schedule.decay ** (step * schedule.temperature_decays // iterations)
        second_moment = schedule.rmsprop_mu * gradient.square() + (1 - schedule.rmsprop_mu) * second_moment
        proposal = pose - step_size * gradient / (second_moment.sqrt() + _RMS_FLOOR)
        switch = torch.rand(contact_index.shape, generator=generator, device=pose.device) < schedule.switch_probability
        redrawn = torch.randint(n_candidates, contact_index.shape, generator=generator, device=pose.device)
        proposal_index = torch.where(switch, redrawn, contact_index)

        proposed, proposal_gradient = _energy_and_gradient(energy, proposal, proposal_index)
        uniform = torch.rand(current.shape, generator=generator, device=pose.device)
        accept = uniform < torch.exp((current - proposed) / temperature)
        pose = torch.where(accept[:, None], proposal, pose)
        contact_index = torch.where(accept[:, None], proposal_index, contact_index)
        current = torch.where(accept, proposed, current)
        gradient = torch.where(accept[:, None], proposal_gradient, gradient)
        accepted += int(accept.sum())
    return AnnealingResult(pose, contact_index, current, accepted / max(1, iterations * len(current)))
