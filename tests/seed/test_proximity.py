import numpy as np
import pytest
import torch

from ugg.seed.proximity import ClusterHierarchy, PointClusters, _first_true, spatial_clusters


@pytest.mark.parametrize("count, size", [(2048, 8), (300, 8), (37, 4), (5, 8)])
def test_spatial_clusters_partition_the_points_into_small_groups(count, size):
    points = np.random.default_rng(count).normal(size=(count, 3))
    groups = spatial_clusters(points, size)
    assert np.array_equal(np.sort(np.concatenate(groups)), np.arange(count))
    assert all(1 <= len(group) <= size for group in groups)
    if count == 2048:  # a power of two splits into full groups
        assert {len(group) for group in groups} == {size}
    assert all(np.array_equal(a, b) for a, b in zip(groups, spatial_clusters(points, size)))


def test_cluster_spheres_cover_their_members_and_group_neighbours():
    points = np.random.default_rng(0).uniform(-0.1, 0.1, size=(2048, 3))
    clusters = PointClusters(points, spatial_clusters(points, 8), torch.float64, "cpu")
    members = torch.as_tensor(points)[clusters.members]
    distance = (members - clusters.centre[:, None, :]).norm(dim=-1)
    assert (distance[clusters.valid] <= clusters.radius[:, None].expand_as(distance)[clusters.valid]).all()
    # Neighbours, not a random split: a group's sphere is far smaller than the cloud.
    assert clusters.radius.median() < 0.05


def test_fine_groups_lie_inside_their_coarse_group():
    points = np.random.default_rng(1).normal(size=(1000, 3))
    hierarchy = ClusterHierarchy(points, spatial_clusters(points, 64), 8, torch.float64, "cpu")
    for coarse, (children, valid) in enumerate(zip(hierarchy.children, hierarchy.child_valid)):
        coarse_members = set(hierarchy.coarse.members[coarse][hierarchy.coarse.valid[coarse]].tolist())
        fine_members = {
            point
            for child in children[valid].tolist()
            for point in hierarchy.fine.members[child][hierarchy.fine.valid[child]].tolist()
        }
        assert fine_members == coarse_members


@pytest.mark.parametrize("density", [0.0, 0.03, 0.5, 1.0])
def test_first_true_is_the_stable_argsort_of_the_mask(density):
    generator = torch.Generator().manual_seed(int(density * 100))
    mask = torch.rand(17, 300, generator=generator) < density
    mask[3] = False  # a row with nothing inside
    order, valid = _first_true(mask)
    count = max(int(mask.sum(dim=1).max()), 1)
    expected = torch.argsort((~mask).to(torch.uint8), dim=1, stable=True)[:, :count]
    assert torch.equal(order, expected) and torch.equal(valid, torch.gather(mask, 1, expected))
