"""Point-cloud tokens for the transformers: FPS + kNN grouping down, inverse-distance interpolation back up.

One implementation shared by the physics discriminator and the UGG diffusion
model (paper §3.1 and appendix B.4: "tokenized using the farthest-point
sampling and k-nearest-neighbor grouping", PointNet++ set abstraction; DESIGN
§7: "FPS + kNN grouping down, and back up at the output").

Everything is batched over a leading ``B`` and deterministic: farthest-point
sampling starts at index 0 and breaks ties by the lowest index, the networks
use no batch statistics (LayerNorm, not BatchNorm), so one cloud gives the same
tokens alone or inside any batch.
"""

from __future__ import annotations

import hashlib
import itertools
from collections import OrderedDict
from collections.abc import Callable
from typing import NamedTuple

import torch
from torch import nn

from ugg.errors import BadInput


def farthest_point_sample(points: torch.Tensor, m: int) -> torch.Tensor:
    """Indices ``(B, m)`` of ``m`` farthest points of each cloud ``(B, N, 3)``.

    The first index is 0; each next one is the point farthest from those chosen
    so far (the lowest index among equals), so the result depends only on the
    coordinates and their order.
    """
    if points.ndim != 3 or points.shape[-1] != 3:
        raise BadInput(f"points must be (B, N, 3), got {tuple(points.shape)}")
    batch, n_points, _ = points.shape
    if not 0 < m <= n_points:
        raise BadInput(f"cannot sample {m} of {n_points} points")
    chosen = torch.zeros(batch, m, dtype=torch.long, device=points.device)
    with torch.no_grad():
        # Channel-first with the three squares summed by hand: a reduction over a
        # last axis of length 3 is an order of magnitude slower on CPU.
        x, y, z = points.detach().permute(2, 0, 1).contiguous()
        nearest_chosen = torch.full((batch, n_points), float("inf"), dtype=points.dtype, device=points.device)
        latest = torch.zeros(batch, 1, dtype=torch.long, device=points.device)
        for step in range(1, m):
            dx = x - x.gather(1, latest)
            dy = y - y.gather(1, latest)
            dz = z - z.gather(1, latest)
            nearest_chosen = torch.minimum(nearest_chosen, dx * dx + dy * dy + dz * dz)
            # argmax returns the first maximum, which is the tie-break documented above.
            latest = torch.argmax(nearest_chosen, dim=1, keepdim=True)
            chosen[:, step] = latest[:, 0]
    return chosen


def knn(query: torch.Tensor, points: torch.Tensor, k: int) -> torch.Tensor:
    """Indices ``(B, M, k)`` of the ``k`` points ``(B, N, 3)`` nearest each query ``(B, M, 3)``, nearest first."""
    if query.shape[0] != points.shape[0] or query.shape[-1] != 3 or points.shape[-1] != 3:
        raise BadInput(f"query {tuple(query.shape)} and points {tuple(points.shape)} must be (B, M, 3) and (B, N, 3)")
    if not 0 < k <= points.shape[1]:
        raise BadInput(f"cannot take {k} neighbours of {points.shape[1]} points")
    distances = torch.cdist(query, points)
    return torch.topk(distances, k, dim=-1, largest=False, sorted=True).indices


def gather_points(values: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """``values (B, N, C)`` picked by ``indices (B, M)`` -> ``(B, M, C)``."""
    batch_rows = torch.arange(values.shape[0], device=values.device).unsqueeze(1)
    return values[batch_rows, indices]


def group_points(values: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """``values (B, N, C)`` picked by neighbour ``indices (B, M, k)`` -> ``(B, M, k, C)``."""
    batch_rows = torch.arange(values.shape[0], device=values.device).view(-1, 1, 1)
    return values[batch_rows, indices]


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for index, (size_in, size_out) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(size_in, size_out))
        if index < len(sizes) - 2:
            layers += [nn.LayerNorm(size_out), nn.GELU()]
    return nn.Sequential(*layers)


class PointGrouping(NamedTuple):
    """Which points a tokenizer groups: FPS ``centre_index`` (B, M) and kNN ``neighbour_index`` (B, M, k).

    It depends only on the coordinates, so callers that see one cloud many times
    (every candidate of an object, every epoch) compute it once and pass it back.
    """

    centre_index: torch.Tensor
    neighbour_index: torch.Tensor

    def expand(self, batch: int) -> PointGrouping:
        """The grouping of one cloud (batch 1) repeated for ``batch`` rows of that same cloud, without copies."""
        return PointGrouping(self.centre_index.expand(batch, -1), self.neighbour_index.expand(batch, -1, -1))

    def select(self, rows: torch.Tensor | slice) -> PointGrouping:
        return PointGrouping(self.centre_index[rows], self.neighbour_index[rows])


class PointTokenizer(nn.Module):
    """A cloud ``(B, N, 3)`` (+ optional features ``(B, N, F)``) -> ``n_centres`` tokens of ``width``.

    Centres are farthest-point samples; each gathers its ``k`` nearest points,
    a shared MLP embeds their offsets from the centre (divided by
    ``local_scale``) with their features, and a max over the group gives the
    token (PointNet++ set abstraction). The centre's own position (divided by
    ``position_scale``) is embedded and added, so tokens know where they are:
    the discriminator's question, how the hand sits against the surface, needs
    absolute positions. Both scales are in the caller's units; pick them so the
    inputs are of order one.
    """

    def __init__(
        self,
        n_centres: int,
        k: int,
        width: int,
        in_features: int = 0,
        hidden: int | None = None,
        position_scale: float = 1.0,
        local_scale: float = 1.0,
    ) -> None:
        super().__init__()
        hidden = hidden or width
        self.n_centres = n_centres
        self.k = k
        self.width = width
        self.in_features = in_features
        self.position_scale = float(position_scale)
        self.local_scale = float(local_scale)
        self.local = _mlp([3 + in_features, hidden, width])
        self.position = _mlp([3, hidden, width])

    def group(self, points: torch.Tensor) -> PointGrouping:
        """FPS centres and their kNN groups of ``points (B, N, 3)``; no gradients flow through indices."""
        with torch.no_grad():
            centre_index = farthest_point_sample(points, self.n_centres)
            neighbours = knn(gather_points(points, centre_index), points, self.k)
        return PointGrouping(centre_index, neighbours)

    def forward(
        self,
        points: torch.Tensor,
        features: torch.Tensor | None = None,
        grouping: PointGrouping | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(centres (B, M, 3), tokens (B, M, width))`` with ``M = n_centres``.

        ``grouping`` is :meth:`group` of these same points, computed earlier;
        passing it gives the same tokens without the FPS and kNN work.
        """
        if (features is None) != (self.in_features == 0):
            raise BadInput(f"this tokenizer takes {self.in_features} per-point features, got {features is not None}")
        if grouping is None:
            grouping = self.group(points)
        centres = gather_points(points, grouping.centre_index)
        neighbours = grouping.neighbour_index
        offsets = (group_points(points, neighbours) - centres.unsqueeze(2)) / self.local_scale
        if features is not None:
            offsets = torch.cat([offsets, group_points(features, neighbours)], dim=-1)
        tokens = self.local(offsets).amax(dim=2) + self.position(centres / self.position_scale)
        return centres, tokens


class PointUpsampler(nn.Module):
    """Tokens at centres ``(B, M, C)`` -> per-point features ``(B, N, width)`` (the U-ViT's way back up).

    Each point takes the inverse-distance-weighted mean of its ``k`` nearest
    centres' tokens (PointNet++ feature propagation), concatenated with its own
    position (divided by ``position_scale``) and optional skip features
    ``(B, N, F)``, through an MLP.
    """

    def __init__(
        self,
        token_width: int,
        width: int,
        k: int = 3,
        skip_features: int = 0,
        hidden: int | None = None,
        position_scale: float = 1.0,
        eps: float = 1e-8,
    ) -> None:
        super().__init__()
        self.k = k
        self.skip_features = skip_features
        self.position_scale = float(position_scale)
        self.eps = eps
        self.mlp = _mlp([token_width + 3 + skip_features, hidden or width, width])

    def forward(
        self,
        centres: torch.Tensor,
        tokens: torch.Tensor,
        points: torch.Tensor,
        skip: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Per-point features ``(B, N, width)`` for ``points (B, N, 3)``."""
        if (skip is None) != (self.skip_features == 0):
            raise BadInput(f"this upsampler takes {self.skip_features} skip features, got {skip is not None}")
        k = min(self.k, centres.shape[1])
        nearest = knn(points, centres, k)
        distance = (group_points(centres, nearest) - points.unsqueeze(2)).norm(dim=-1)
        weights = 1.0 / (distance + self.eps)
        weights = weights / weights.sum(dim=-1, keepdim=True)
        interpolated = (group_points(tokens, nearest) * weights.unsqueeze(-1)).sum(dim=2)
        parts = [interpolated, points / self.position_scale]
        if skip is not None:
            parts.append(skip)
        return self.mlp(torch.cat(parts, dim=-1))


class GroupingCache:
    """Remembers the grouping of each distinct cloud, keyed by a digest of its coordinates' bytes.

    Training and validation see each (object, scale) cloud in many rows and
    every epoch; FPS + kNN of 2048 points costs as much as the rest of a
    discriminator step. ``group`` is a tokenizer's ``group``; the cache holds at
    most ``max_entries`` clouds (oldest dropped first) as int16 indices when
    ``N`` fits. A cached grouping equals a fresh one: both are per-row and
    deterministic.
    """

    def __init__(self, group: Callable[[torch.Tensor], PointGrouping], max_entries: int = 4096) -> None:
        self._group = group
        self._max_entries = max_entries
        self._entries: OrderedDict[bytes, tuple[torch.Tensor, torch.Tensor]] = OrderedDict()
        self.hits = 0
        self.misses = 0

    def __call__(self, points: torch.Tensor) -> PointGrouping:
        rows = points.detach().cpu().contiguous()
        keys = [_cloud_digest(row) for row in rows]
        unique_missing: dict[bytes, int] = {}
        for index, key in enumerate(keys):
            if key not in self._entries and key not in unique_missing:
                unique_missing[key] = index
        if unique_missing:
            fresh = self._group(points[list(unique_missing.values())])
            small = points.shape[1] <= torch.iinfo(torch.int16).max
            for position, key in enumerate(unique_missing):
                centre, neighbours = fresh.centre_index[position], fresh.neighbour_index[position]
                if small:
                    centre, neighbours = centre.to(torch.int16), neighbours.to(torch.int16)
                self._entries[key] = (centre.cpu(), neighbours.cpu())
            while len(self._entries) > self._max_entries:
                self._entries.popitem(last=False)
        self.misses += len(unique_missing)
        self.hits += len(keys) - len(unique_missing)
        centres, neighbours = [], []
        for key in keys:
            entry = self._entries.get(key)
            if entry is None:  # evicted within this very call (max_entries smaller than the batch)
                return self._group(points)
            centres.append(entry[0])
            neighbours.append(entry[1])
        return PointGrouping(
            torch.stack(centres).to(device=points.device, dtype=torch.long),
            torch.stack(neighbours).to(device=points.device, dtype=torch.long),
        )


def _cloud_digest(cloud: torch.Tensor) -> bytes:
    digest = hashlib.blake2b(digest_size=16)
    digest.update(f"{cloud.dtype}{tuple(cloud.shape)}".encode())
    digest.update(cloud.numpy().tobytes())
    return digest.digest()
