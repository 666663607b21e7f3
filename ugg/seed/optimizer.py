"""The seed optimizer: Adam with restarts on the grasp energy.

Each of ``restarts`` runs starts from fresh poses and contact indices, holds
the contacts fixed and descends the energy with Adam, the learning rate
falling to 0 on a cosine over the run so that every hand settles; each hand
then keeps the run that ended at the lower energy. Contacts are a discrete
choice that gradients cannot make: the restarts make it by selection.

Chosen by measurement over DexGraspNet's annealing (RMSProp proposals with
Metropolis acceptance and random contact switches): at the same 600 energy
gradients per hand, in the SAPIEN trials, two restarts gave 67.6 % success and
41.4 % all-six against the annealing's 64.5 % and 26.6 % (benchmarks/README.md).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from ugg.seed.params import AdamRestarts

#: E(pose (B, 31), contact_index (B, K)) -> energy (B,), differentiable in pose.
EnergyFunction = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]

#: Fresh (pose (B, 31), contact_index (B, K)) for one run; drawn from the caller's seeded streams.
StartFunction = Callable[[], tuple[torch.Tensor, torch.Tensor]]


def descend(
    energy: EnergyFunction, pose: torch.Tensor, contact_index: torch.Tensor, steps: int, learning_rate: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """``steps`` Adam steps on the poses with the contacts fixed: (poses, their energies), both detached."""
    pose = pose.detach().clone().requires_grad_(True)
    optimizer = torch.optim.Adam([pose], lr=learning_rate)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=max(steps, 1))
    for _ in range(steps):
        optimizer.zero_grad()
        energy(pose, contact_index).sum().backward()
        optimizer.step()
        schedule.step()
    with torch.no_grad():
        return pose.detach(), energy(pose, contact_index)


def adam_with_restarts(energy: EnergyFunction, start: StartFunction, iterations: int, settings: AdamRestarts) -> torch.Tensor:
    """The lowest-energy final pose (B, 31) of each hand over ``settings.restarts`` runs from ``start()``."""
    best_pose, best_energy = None, None
    for _ in range(settings.restarts):
        pose, final = descend(energy, *start(), iterations // settings.restarts, settings.learning_rate)
        if best_pose is None:
            best_pose, best_energy = pose, final
            continue
        # Strictly lower: a tie keeps the earlier run, so the choice is reproducible.
        better = final < best_energy
        best_pose = torch.where(better[:, None], pose, best_pose)
        best_energy = torch.where(better, final, best_energy)
    return best_pose
