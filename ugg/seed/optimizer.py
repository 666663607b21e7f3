"""The seed optimizers: DexGraspNet's annealing, and Adam with restarts to compare it with.

Annealing (DexGraspNet): RMSProp proposals accepted by a Metropolis test.

Each step proposes, for every hand, an RMSProp step on the pose and a random
re-draw of each contact index with probability ``switch_probability``; the
proposal is accepted with probability ``min(1, exp((E - E') / T))``, with the
temperature ``T`` and the step size decaying geometrically. One deliberate
difference from DexGraspNet: the RMSProp second moment is kept per hand, not
averaged over the batch, so a hand's trajectory does not depend on which other
hands share its batch.

Adam with restarts: each of ``restarts`` runs starts from fresh poses and
contact indices, holds the contacts fixed and descends the energy with Adam;
each hand keeps the run that ended lowest.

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
    """Step size and temperature schedules (DexGraspNet's names and defaults).

    At step t the step size is ``step_size * decay ** (t // step_size_period)``
    and the temperature ``starting_temperature * decay ** (t // annealing_period)``;
    ``rmsprop_mu`` is the weight of the newest squared gradient.
    """

    kind: str = "annealing"
    step_size: float = 0.005
    step_size_period: int = 50
    starting_temperature: float = 18.0
    annealing_period: int = 30
    temperature_decay: float = 0.95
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
        step_size = schedule.step_size * schedule.temperature_decay ** (step // schedule.step_size_period)
        temperature = schedule.starting_temperature * schedule.temperature_decay ** (step // schedule.annealing_period)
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


@dataclass(frozen=True)
class AdamRestarts:
    """Adam with restarts: ``restarts`` runs of ``iterations / restarts`` steps at
    ``learning_rate``, whose cosine decay to 0 over a run settles each hand."""

    kind: str = "adam-restarts"
    restarts: int = 4
    learning_rate: float = 0.002


def descend(
    energy: EnergyFunction, pose: torch.Tensor, contact_index: torch.Tensor, iterations: int, learning_rate: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """``iterations`` Adam steps on the poses with the contacts fixed: (poses, final energies)."""
    pose = pose.detach().clone().requires_grad_(True)
    optimizer = torch.optim.Adam([pose], lr=learning_rate)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=max(iterations, 1))
    for _ in range(iterations):
        optimizer.zero_grad()
        energy(pose, contact_index).sum().backward()
        optimizer.step()
        schedule.step()
    with torch.no_grad():
        return pose.detach(), energy(pose, contact_index)
