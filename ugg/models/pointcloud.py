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

import itertools

import torch
from torch import nn


def farthest_point_sample(points: torch.Tensor, m: int) -> torch.Tensor:
    """Indices ``(B, m)`` of ``m`` farthest points of each cloud ``(B, N, 3)``.

    The first index is 0; each next one is the point farthest from those chosen
    so far (the lowest index among equals), so the result depends only on the
    coordinates and their order.
    """
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"points must be (B, N, 3), got {tuple(points.shape)}")
    batch, n_points, _ = points.shape
    if not 0 < m <= n_points:
        raise ValueError(f"cannot sample {m} of {n_points} points")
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
        raise ValueError(f"query {tuple(query.shape)} and points {tuple(points.shape)} must be (B, M, 3) and (B, N, 3)")
    if not 0 < k <= points.shape[1]:
        raise ValueError(f"cannot take {k} neighbours of {points.shape[1]} points")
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

    def forward(self, points: torch.Tensor, features: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(centres (B, M, 3), tokens (B, M, width))`` with ``M = n_centres``."""
        if (features is None) != (self.in_features == 0):
            raise ValueError(f"this tokenizer takes {self.in_features} per-point features, got {features is not None}")
        centre_index = farthest_point_sample(points, self.n_centres)
        centres = gather_points(points, centre_index)
        neighbours = knn(centres, points, self.k)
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
            raise ValueError(f"this upsampler takes {self.skip_features} skip features, got {skip is not None}")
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
