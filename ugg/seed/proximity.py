"""The seed energy's penetration terms, computed only where a penetration can be.

Both penetration terms sum depths of points inside hand primitives: object
points inside the hand (E_pen) and hand surface points inside the primitives
of other links (E_spen). In a grasp nearly every (point, primitive) pair is far
apart and adds exactly 0, yet evaluating all of them was most of a seed step.

So points are grouped, once, into small spatial clusters (a centre and a
radius that covers every member). A primitive's inside-positive signed distance
``d`` is 1-Lipschitz, so a member ``p`` of a cluster with centre ``c`` and radius
``r`` has ``d(p) <= d(c) + r``: when ``d(c) <= -r`` no member is inside and the
whole cluster adds 0 to the sum and to its gradient. Testing the few cluster
centres is cheap; the exact distance then runs only on the members of the
clusters that pass. The sums are those of ``ugg.hand.distance.pen_sum`` and
``self_penetration``, up to the order of floating-point additions.
"""

from __future__ import annotations

import numpy as np
import torch

from ugg.errors import BadInput
from ugg.hand.distance import (
    approximate_primitive_distances,
    placed_union_distance,
    selected_distance,
    self_collision_pairs,
)
from ugg.hand.geometry import HandPoints, Primitives
from ugg.hand.kinematics import LinkFrames

#: Added to every cluster radius so that rounding in the centre's distance
#: (``approximate_primitive_distances``: its error δ in a squared distance,
#: about 1e-7 m² in float32, stays harmless while δ < 2 × margin × (capsule
#: radius + cluster radius), here 1.4e-6 m²) cannot drop a cluster that has a
#: member inside; a larger radius only costs time, never changes a sum.
RADIUS_MARGIN_M = 1e-4


def spatial_clusters(points: np.ndarray, size: int) -> list[np.ndarray]:
    """Indices of ``points`` (N, 3) in groups of at most ``size`` spatial neighbours.

    Recursive median splits along the widest axis of each group (a balanced
    k-d partition): deterministic, and 2^k points give groups of exactly
    ``size`` when ``size`` is a power of two.
    """
    if size < 1:
        raise BadInput(f"cluster size must be at least 1, got {size}")
    groups, pending = [], [np.arange(len(points))]
    while pending:
        members = pending.pop()
        if len(members) <= size:
            groups.append(members)
            continue
        spread = points[members].max(axis=0) - points[members].min(axis=0)
        ordered = members[np.argsort(points[members, int(spread.argmax())], kind="stable")]
        half = len(ordered) // 2
        pending += [ordered[half:], ordered[:half]]
    return groups


class PointClusters:
    """Groups of points as padded index tensors, with covering spheres.

    ``members`` (C, S): point indices, padded with 0 where ``valid`` (C, S) is
    False; ``centre`` (C, 3) and ``radius`` (C,), the margin included, cover the
    valid members of each group (in the points' own frame).
    """

    def __init__(self, points: np.ndarray, groups: list[np.ndarray], dtype: torch.dtype, device: torch.device | str):
        points = np.asarray(points, dtype=np.float64)
        size = max(len(group) for group in groups)
        members = np.zeros((len(groups), size), dtype=np.int64)
        valid = np.zeros((len(groups), size), dtype=bool)
        centre = np.zeros((len(groups), 3))
        radius = np.zeros(len(groups))
        for index, group in enumerate(groups):
            members[index, : len(group)] = group
            valid[index, : len(group)] = True
            box_low, box_high = points[group].min(axis=0), points[group].max(axis=0)
            centre[index] = (box_low + box_high) / 2
            radius[index] = np.linalg.norm(points[group] - centre[index], axis=1).max() + RADIUS_MARGIN_M
        self.members = torch.as_tensor(members, device=device)
        self.valid = torch.as_tensor(valid, device=device)
        self.centre = torch.as_tensor(centre, dtype=dtype, device=device)
        self.radius = torch.as_tensor(radius, dtype=dtype, device=device)


class ClusterHierarchy:
    """Coarse groups of points, each split into fine groups of at most ``fine_size``.

    ``coarse`` and ``fine`` are their ``PointClusters``; ``children`` (Cc, F)
    lists the fine groups of each coarse group (padded with 0 where
    ``child_valid`` is False). A fine group lies inside its coarse group, so a
    coarse sphere that cannot reach a primitive rules out all its children.
    """

    def __init__(self, points: np.ndarray, coarse_groups: list[np.ndarray], fine_size: int, dtype: torch.dtype, device):
        fine_groups, children = [], []
        for group in coarse_groups:
            split = [group[part] for part in spatial_clusters(points[group], fine_size)]
            children.append(np.arange(len(fine_groups), len(fine_groups) + len(split)))
            fine_groups += split
        self.coarse = PointClusters(points, coarse_groups, dtype, device)
        self.fine = PointClusters(points, fine_groups, dtype, device)
        width = max(len(child) for child in children)
        padded = np.zeros((len(children), width), dtype=np.int64)
        valid = np.zeros((len(children), width), dtype=bool)
        for index, child in enumerate(children):
            padded[index, : len(child)], valid[index, : len(child)] = child, True
        self.children = torch.as_tensor(padded, device=device)
        self.child_valid = torch.as_tensor(valid, device=device)

    def reaching_children(
        self,
        triples: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
        placed_centres: torch.Tensor,
        frames: LinkFrames,
        prims: Primitives,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The (hand, fine group, primitive) triples (three (T',) tensors) whose sphere reaches
        the primitive, among the children of coarse triples (hand, coarse group, primitive);
        ``placed_centres`` (T, F, 3) are those children's centres in each hand's palm frame."""
        hand, coarse, prim = triples
        child = self.children[coarse]
        distance = _distance_to(_into_primitive_frames(placed_centres, frames, hand, prim), prims, prim)
        row, column = ((distance > -self.fine.radius[child]) & self.child_valid[coarse]).nonzero(as_tuple=True)
        return hand[row], child[row, column], prim[row]


def _first_true(mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per row of ``mask`` (B, C): the column indices (B, H) of its True entries first, in
    order, then its False ones, in order, H the largest count in the batch (at least 1), and
    whether each is True (B, H): the stable argsort of ``~mask``, without the sort."""
    true_count = mask.sum(dim=1, keepdim=True)
    count = max(int(true_count.max()), 1)
    # Each column's place in that order: its rank among the True columns, or after them its
    # rank among the False ones (running counts); scattering the columns to their places
    # inverts the permutation.
    place = torch.where(mask, mask.cumsum(dim=1) - 1, true_count + (~mask).cumsum(dim=1) - 1)
    columns = torch.arange(mask.shape[1], device=mask.device).expand_as(place)
    order = torch.empty_like(place).scatter_(1, place, columns)[:, :count]
    return order, torch.gather(mask, 1, order)


def _distance_to(local: torch.Tensor, prims: Primitives, prim: torch.Tensor) -> torch.Tensor:
    """Inside-positive distances (T, S) of points (T, S, 3), given in the frames of primitives ``prim`` (T,)."""
    return selected_distance(local, prims, prim[:, None].expand(local.shape[:-1]))


def _into_primitive_frames(
    placed: torch.Tensor, frames: LinkFrames, hand: torch.Tensor, prim: torch.Tensor
) -> torch.Tensor:
    """Points (T, S, 3) in hand ``hand``'s frame expressed in the frame of its primitive ``prim`` (T,)."""
    return (placed - frames.translation[hand, prim][:, None, :]) @ frames.rotation[hand, prim]


class ObjectPenetration:
    """E_pen of hands on one object: the summed depth of object points (N, 3) inside each hand.

    The points are grouped in ``coarse_size`` spatial neighbours, each group
    split into groups of ``fine_size``; only the members of a fine group whose
    sphere (and whose coarse group's sphere) reaches into a primitive are
    measured, against that primitive.
    """

    def __init__(self, points: torch.Tensor, coarse_size: int = 64, fine_size: int = 8):
        self.points = points
        cloud = points.detach().cpu().double().numpy()
        self.clusters = ClusterHierarchy(
            cloud, spatial_clusters(cloud, coarse_size), fine_size, points.dtype, points.device
        )

    @torch.no_grad()
    def inside(
        self, translation: torch.Tensor, rotation: torch.Tensor, frames: LinkFrames, prims: Primitives
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Indices (B, M) of the object points inside each hand, in their order and padded to
        the batch's largest count, and a mask (B, M) of the real ones among the padding."""
        clusters = self.clusters
        coarse_centres = (clusters.coarse.centre - translation[:, None, :]) @ rotation
        reach = approximate_primitive_distances(coarse_centres, frames, prims)  # (B, Cc, G)
        triples = (reach > -clusters.coarse.radius[:, None]).nonzero(as_tuple=True)
        hand = triples[0]
        fine_centres = clusters.fine.centre[clusters.children[triples[1]]]
        placed_centres = (fine_centres - translation[hand][:, None, :]) @ rotation[hand]
        hand, group, prim = clusters.reaching_children(triples, placed_centres, frames, prims)
        members = clusters.fine.members[group]  # (T, S)
        placed = (self.points[members] - translation[hand][:, None, :]) @ rotation[hand]
        distance = _distance_to(_into_primitive_frames(placed, frames, hand, prim), prims, prim)
        pair, member = ((distance > 0) & clusters.fine.valid[group]).nonzero(as_tuple=True)
        inside = torch.zeros(translation.shape[0], len(self.points), dtype=torch.bool, device=translation.device)
        # Every write is True, so repeated (hand, point) pairs cannot make the result depend on order.
        inside[hand[pair], members[pair, member]] = True
        return _first_true(inside)

    def depth_sum(
        self, translation: torch.Tensor, rotation: torch.Tensor, frames: LinkFrames, prims: Primitives
    ) -> torch.Tensor:
        """``pen_sum`` (B,) for palms at ``translation`` (B, 3) and ``rotation`` (B, 3, 3) in the
        object frame, with the primitives at ``frames`` (B, G, ...) in the palm frame.

        Only the points found inside enter the differentiable pass: the others
        add 0 to the sum and to its gradient.
        """
        index, inside = self.inside(translation, rotation, frames, prims)
        local = (self.points[index] - translation[:, None, :]) @ rotation
        depth = torch.relu(placed_union_distance(local, frames, prims))
        return torch.where(inside, depth, 0).sum(dim=-1)


class HandSelfPenetration:
    """E_spen: the summed depth of hand surface points inside primitives of other links,
    ``ugg.hand.distance.self_penetration`` (same points, same excluded pairs).

    The points are grouped per link (``cluster_size`` to a group, in the link's
    frame, so a group's sphere moves with its link); a (group, primitive) pair
    is measured only when the pair counts and the sphere reaches the primitive.
    """

    def __init__(self, hand, hand_points: HandPoints, prims: Primitives, cluster_size: int = 8):
        groups = []
        for link in np.unique(hand_points.link):
            on_link = np.flatnonzero(hand_points.link == link)
            groups += [on_link[group] for group in spatial_clusters(hand_points.points[on_link], cluster_size)]
        dtype, device = prims.radius.dtype, prims.radius.device
        self.clusters = PointClusters(hand_points.points, groups, dtype, device)
        self.points = torch.tensor(np.asarray(hand_points.points), dtype=dtype, device=device)
        link_of_group = np.array([hand_points.link[group[0]] for group in groups])
        self.link = torch.as_tensor(link_of_group, device=device)
        self.counted = self_collision_pairs(hand, link_of_group, device)  # (C, G)

    def depth_sum(self, links: LinkFrames, frames: LinkFrames, prims: Primitives) -> torch.Tensor:
        """``self_penetration`` (B,) for link frames ``links`` (B, L, ...) and primitive frames
        ``frames`` (B, G, ...), both in the palm frame."""
        clusters, batch = self.clusters, links.rotation.shape[0]
        with torch.no_grad():
            centres = (links.rotation[:, self.link] @ clusters.centre[:, :, None]).squeeze(-1) + links.translation[
                :, self.link
            ]
            reach = approximate_primitive_distances(centres, frames, prims)  # (B, C, G)
            hand, group, prim = ((reach > -clusters.radius[:, None]) & self.counted).nonzero(as_tuple=True)
        slots = clusters.members.shape[0] * len(prims.names)
        energy = torch.zeros(batch, slots, dtype=links.rotation.dtype, device=links.rotation.device)
        if len(hand) == 0:
            return energy.sum(dim=-1)
        link = self.link[group]
        placed = (
            self.points[clusters.members[group]] @ links.rotation[hand, link].transpose(-1, -2)
            + links.translation[hand, link][:, None, :]
        )
        distance = _distance_to(_into_primitive_frames(placed, frames, hand, prim), prims, prim)
        depth = torch.where(clusters.valid[group], torch.relu(distance), 0).sum(dim=-1)
        # Each (hand, group, primitive) has its own slot: no accumulation, so the
        # sum below has one order whatever the thread count.
        return energy.index_put((hand, group * len(prims.names) + prim), depth).sum(dim=-1)
