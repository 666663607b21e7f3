import pytest
import torch

from ugg.seed.optimizer import AdamRestarts, adam_with_restarts, cosine_step_sizes, descend
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")


def _bowl(pose: torch.Tensor, contact_index: torch.Tensor) -> torch.Tensor:
    """A quadratic bowl around 1 plus 100 per unit of the first contact index."""
    return (pose - 1).square().sum(dim=1) + 100 * contact_index[:, 0].to(pose.dtype)


def test_descent_settles_at_the_minimum_of_a_bowl():
    start = torch.zeros(3, SHADOW.pose_dim)
    pose, energy = descend(_bowl, start, torch.zeros(3, 1, dtype=torch.long), steps=400, learning_rate=0.05)
    assert torch.allclose(pose, torch.ones_like(pose), atol=1e-2)
    assert (energy < 1e-2).all() and not pose.requires_grad


def test_each_hand_keeps_its_lowest_energy_run():
    runs = iter(
        [
            (torch.zeros(4, SHADOW.pose_dim), torch.tensor([[0], [1], [0], [1]])),  # energies 31, 131, 31, 131
            (torch.ones(4, SHADOW.pose_dim), torch.tensor([[1], [0], [1], [0]])),  # energies 100, 0, 100, 0
        ]
    )
    # No steps: each run ends where it started, so the choice alone decides.
    chosen = adam_with_restarts(_bowl, lambda: next(runs), iterations=0, settings=AdamRestarts(restarts=2))
    assert torch.equal(chosen[:, 0], torch.tensor([0.0, 1.0, 0.0, 1.0]))


def test_iterations_are_split_over_the_restarts_which_descend_as_one_batch():
    calls = []

    def counting(pose, contact_index):
        calls.append(len(pose))
        return _bowl(pose, contact_index)

    def start():
        return torch.zeros(2, SHADOW.pose_dim), torch.zeros(2, 1, dtype=torch.long)

    adam_with_restarts(counting, start, iterations=30, settings=AdamRestarts(restarts=3))
    assert calls == [3 * 2] * (10 + 1)  # 10 steps of all three runs' hands and one final evaluation


def test_batched_restarts_are_the_runs_one_after_another():
    """Side by side or in turn, each run is the same descent, and each hand keeps its lower run."""
    generator = torch.Generator().manual_seed(0)
    indices = (torch.tensor([[0], [1], [0], [1]]), torch.tensor([[1], [0], [0], [1]]))  # hands 2 and 3: the bowl decides
    starts = [(torch.randn(4, SHADOW.pose_dim, generator=generator), index) for index in indices]
    runs = iter(starts)
    chosen = adam_with_restarts(_bowl, lambda: next(runs), iterations=40, settings=AdamRestarts(restarts=2, learning_rate=0.05))
    (first, first_energy), (second, second_energy) = (descend(_bowl, *start, steps=20, learning_rate=0.05) for start in starts)
    expected = torch.where((second_energy < first_energy)[:, None], second, first)
    assert not torch.equal(first, second) and (second_energy < first_energy).any() and (second_energy >= first_energy).any()
    assert torch.equal(chosen, expected)


def test_settings_are_validated():
    with pytest.raises(ValueError):
        AdamRestarts(restarts=0)
    with pytest.raises(ValueError):
        AdamRestarts(learning_rate=0.0)


@pytest.mark.parametrize("steps", [1, 2, 37, 300])
def test_descent_is_torch_adam_under_cosine_annealing_to_the_bit(steps):
    """`descend` calls torch's Adam function directly (building an Optimizer imports torch._dynamo, seconds
    per worker); it must take exactly the steps of the Adam class under CosineAnnealingLR."""
    generator = torch.Generator().manual_seed(steps)
    start = torch.randn(8, 31, generator=generator)
    weights = torch.rand(31, generator=generator) + 0.1

    def energy(pose, _contacts):
        return (weights * (pose - 0.3).pow(2)).sum(dim=-1) + 0.1 * pose.sin().sum(dim=-1)

    pose = start.clone().requires_grad_(True)
    optimizer = torch.optim.Adam([pose], lr=0.005)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=steps)
    expected_rates = []
    for _ in range(steps):
        expected_rates.append(optimizer.param_groups[0]["lr"])
        optimizer.zero_grad()
        energy(pose, None).sum().backward()
        optimizer.step()
        schedule.step()

    assert cosine_step_sizes(0.005, steps) == expected_rates
    result, final = descend(energy, start, torch.zeros(8, 1, dtype=torch.long), steps, 0.005)
    assert torch.equal(result, pose.detach())
    assert torch.equal(final, energy(pose.detach(), None))
