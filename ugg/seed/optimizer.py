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

import math
from collections.abc import Callable

import torch

from ugg.seed.params import AdamRestarts

#: E(pose (B, 31), contact_index (B, K)) -> energy (B,), differentiable in pose.
EnergyFunction = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]

#: Fresh (pose (B, 31), contact_index (B, K)) for one run; drawn from the caller's seeded streams.
StartFunction = Callable[[], tuple[torch.Tensor, torch.Tensor]]


def cosine_step_sizes(learning_rate: float, steps: int) -> list[float]:
    """The step size of each of ``steps`` Adam steps under torch's ``CosineAnnealingLR(T_max=steps)``
    (falling from ``learning_rate`` towards 0), by the scheduler's own recursion so that the floats
    are the scheduler's to the bit (``tests/seed/test_optimizer.py`` pins it)."""
    period = max(steps, 1)
    sizes = [learning_rate]
    for epoch in range(1, steps):
        sizes.append((1 + math.cos(math.pi * epoch / period)) / (1 + math.cos(math.pi * (epoch - 1) / period)) * sizes[-1])
    return sizes[:steps]


def descend(
    energy: EnergyFunction, pose: torch.Tensor, contact_index: torch.Tensor, steps: int, learning_rate: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """``steps`` Adam steps on the poses with the contacts fixed: (poses, their energies), both detached.

    The update is torch's own Adam (``torch.optim.adam.adam``, the function the ``Adam`` class runs
    on CPU tensors), called directly: building a ``torch.optim.Optimizer`` imports ``torch._dynamo``,
    which cost every fresh worker process 0.8 to 1.4 s before its first grasp (measured).
    """
    from torch.optim.adam import adam

    pose = pose.detach().clone().requires_grad_(True)
    first_moment, second_moment = torch.zeros_like(pose), torch.zeros_like(pose)
    step_count = torch.tensor(0.0)
    for step_size in cosine_step_sizes(learning_rate, steps):
        pose.grad = None
        energy(pose, contact_index).sum().backward()
        with torch.no_grad():
            adam(
                [pose], [pose.grad], [first_moment], [second_moment], [], [step_count],
                foreach=False, amsgrad=False, beta1=0.9, beta2=0.999, lr=step_size, weight_decay=0.0, eps=1e-8, maximize=False,
            )
    with torch.no_grad():
        return pose.detach(), energy(pose, contact_index)


def adam_with_restarts(energy: EnergyFunction, start: StartFunction, iterations: int, settings: AdamRestarts) -> torch.Tensor:
    """The lowest-energy final pose (B, 31) of each hand over ``settings.restarts`` runs from ``start()``.

    The runs descend together, as one batch of ``restarts * B`` hands: the energy of a hand depends
    on that hand alone, so this is the same descent as one run after another (to the last bit of
    rounding: ``ugg.seed.generator``'s versions), while a step's fixed cost (thousands of small
    tensor ops, most of a step at the round's draws of 16) is paid once for all the runs.
    """
    starts = [start() for _ in range(settings.restarts)]
    count = len(starts[0][0])
    pose, final = descend(
        energy, torch.cat([p for p, _ in starts]), torch.cat([i for _, i in starts]),
        iterations // settings.restarts, settings.learning_rate,
    )
    runs = zip(pose.split(count), final.split(count))
    best_pose, best_energy = next(runs)
    for run_pose, run_energy in runs:
        # Strictly lower: a tie keeps the earlier run, so the choice is reproducible.
        better = run_energy < best_energy
        best_pose = torch.where(better[:, None], run_pose, best_pose)
        best_energy = torch.where(better, run_energy, best_energy)
    return best_pose
