"""FPS, kNN and the point tokenizer / upsampler: exact on clouds small enough to check by brute force."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from ugg.models.pointcloud import (
    GroupingCache,
    PointTokenizer,
    PointUpsampler,
    farthest_point_sample,
    gather_points,
    group_points,
    knn,
)


def _cloud(batch: int, n: int, seed: int) -> torch.Tensor:
    return torch.rand(batch, n, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def _brute_force_fps(points: np.ndarray, m: int) -> list[int]:
    chosen = [0]
    nearest = np.full(len(points), np.inf)
    for _ in range(m - 1):
        nearest = np.minimum(nearest, ((points - points[chosen[-1]]) ** 2).sum(-1))
        chosen.append(int(np.argmax(nearest)))
    return chosen


def test_fps_matches_brute_force_and_starts_at_zero():
    points = _cloud(3, 200, seed=1)
    indices = farthest_point_sample(points, 17)
    assert indices.shape == (3, 17)
    for row in range(3):
        assert indices[row].tolist() == _brute_force_fps(points[row].numpy(), 17)
        assert len(set(indices[row].tolist())) == 17


def test_fps_picks_the_extremes_of_a_line():
    line = torch.linspace(0, 1, 11).view(1, 11, 1) * torch.tensor([1.0, 0.0, 0.0])
    assert farthest_point_sample(line, 3)[0].tolist() == [0, 10, 5]


def test_fps_breaks_ties_by_lowest_index():
    duplicated = torch.zeros(1, 4, 3)
    duplicated[0, 2:] = 1.0  # points 2 and 3 are the same, farthest from 0
    assert farthest_point_sample(duplicated, 2)[0].tolist() == [0, 2]


def test_knn_matches_a_kd_tree():
    points = _cloud(2, 300, seed=2)
    query = _cloud(2, 20, seed=3)
    indices = knn(query, points, 5)
    for row in range(2):
        _, expected = cKDTree(points[row].numpy()).query(query[row].numpy(), k=5)
        assert indices[row].tolist() == expected.tolist()


def test_gather_and_group_pick_rows_per_batch():
    values = torch.arange(2 * 5 * 2, dtype=torch.float32).view(2, 5, 2)
    picked = gather_points(values, torch.tensor([[4, 0], [1, 1]]))
    assert picked.tolist() == [[values[0, 4].tolist(), values[0, 0].tolist()], [values[1, 1].tolist()] * 2]
    grouped = group_points(values, torch.tensor([[[0, 1]], [[2, 3]]]))
    assert grouped.shape == (2, 1, 2, 2)
    assert torch.equal(grouped[1, 0], values[1, 2:4])


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="cannot sample"):
        farthest_point_sample(_cloud(1, 4, 0), 5)
    with pytest.raises(ValueError, match="neighbours"):
        knn(_cloud(1, 2, 0), _cloud(1, 4, 0), 9)


def test_tokenizer_shapes_and_centres_are_fps_points():
    tokenizer = PointTokenizer(n_centres=8, k=6, width=16)
    points = _cloud(2, 64, seed=4).float()
    centres, tokens = tokenizer(points)
    assert centres.shape == (2, 8, 3) and tokens.shape == (2, 8, 16)
    assert torch.equal(centres, gather_points(points, farthest_point_sample(points, 8)))


def test_tokenizer_is_batch_independent_and_order_invariant_within_groups():
    tokenizer = PointTokenizer(n_centres=8, k=6, width=16, in_features=2)
    points = _cloud(3, 64, seed=5).float()
    features = _cloud(3, 64, seed=6)[..., :2].float()
    _, together = tokenizer(points, features)
    _, alone = tokenizer(points[1:2], features[1:2])
    torch.testing.assert_close(together[1:2], alone, rtol=1e-5, atol=1e-6)
    # Shuffling every point except the first (FPS's start) permutes nothing that the
    # tokens depend on: same centres, same groups, max-pool is order-free.
    order = torch.cat(
        [torch.zeros(1, dtype=torch.long), 1 + torch.randperm(63, generator=torch.Generator().manual_seed(7))]
    )
    _, shuffled = tokenizer(points[:, order], features[:, order])
    torch.testing.assert_close(shuffled, together, rtol=1e-5, atol=1e-6)


def test_tokens_see_the_centre_position():
    tokenizer = PointTokenizer(n_centres=4, k=4, width=8)
    points = _cloud(1, 32, seed=8).float()
    _, tokens = tokenizer(points)
    _, moved = tokenizer(points + 0.5)
    assert not torch.allclose(tokens, moved)


def test_tokenizer_gradients_reach_its_weights():
    tokenizer = PointTokenizer(n_centres=4, k=4, width=8)
    _, tokens = tokenizer(_cloud(2, 32, seed=9).float())
    tokens.sum().backward()
    assert all(parameter.grad is not None and parameter.grad.abs().sum() > 0 for parameter in tokenizer.parameters())


def test_upsampler_returns_per_point_features_and_interpolates_exactly_at_centres():
    points = _cloud(2, 40, seed=10).float()
    tokenizer = PointTokenizer(n_centres=5, k=4, width=8)
    centres, tokens = tokenizer(points)
    upsampler = PointUpsampler(token_width=8, width=12, k=3, skip_features=3)
    features = upsampler(centres, tokens, points, skip=points)
    assert features.shape == (2, 40, 12)
    # At a centre itself the inverse-distance weights put all mass on its own token.
    at_centres = upsampler(centres, tokens, centres, skip=centres)
    expected = upsampler.mlp(torch.cat([tokens, centres, centres], dim=-1))
    torch.testing.assert_close(at_centres, expected, rtol=1e-4, atol=1e-5)


def test_same_seed_same_bytes():
    def run() -> bytes:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(123)
            tokenizer = PointTokenizer(n_centres=8, k=6, width=16)
        return tokenizer(_cloud(2, 64, seed=11).float())[1].detach().numpy().tobytes()

    assert run() == run()


def test_a_given_grouping_gives_the_same_tokens_and_the_cache_equals_fresh_groupings():
    tokenizer = PointTokenizer(n_centres=8, k=6, width=16)
    points = _cloud(4, 64, seed=12).float()
    points[2] = points[0]  # the same cloud twice in one batch
    fresh = tokenizer.group(points)
    assert torch.equal(tokenizer(points)[1], tokenizer(points, grouping=fresh)[1])
    calls = []

    def counting_group(batch):
        calls.append(batch.shape[0])
        return tokenizer.group(batch)

    cache = GroupingCache(counting_group, max_entries=10)
    first = cache(points)
    again = cache(points[[3, 2, 1]])
    assert calls == [3]  # three distinct clouds grouped once each, nothing regrouped
    assert torch.equal(first.centre_index, fresh.centre_index)
    assert torch.equal(first.neighbour_index, fresh.neighbour_index)
    assert torch.equal(again.neighbour_index, fresh.neighbour_index[[3, 2, 1]])
    assert (cache.hits, cache.misses) == (4, 3)
    shared = tokenizer.group(points[:1]).expand(3)
    assert torch.equal(tokenizer(points[[0, 0, 2]], grouping=shared)[1], tokenizer(points[[0, 0, 2]])[1])


def test_grouping_cache_keeps_at_most_its_size():
    tokenizer = PointTokenizer(n_centres=4, k=4, width=8)
    cache = GroupingCache(tokenizer.group, max_entries=2)
    points = _cloud(3, 32, seed=13).float()
    grouping = cache(points)  # more distinct clouds than room: still right
    assert torch.equal(grouping.neighbour_index, tokenizer.group(points).neighbour_index)
    assert len(cache._entries) == 2
