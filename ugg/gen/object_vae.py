"""A small point-cloud VAE with LION's latent contract (paper §3.1, DESIGN §7).

LION's weights cannot be fetched here, so this VAE keeps only its interface:
an object's normalised point cloud (B, N, 3) is encoded to a global code g_o
(B, d_g = 128) and per-point local latents l_o (B, N, 3 + d_l), d_l = 1, whose
first three entries are a latent point near the input point (the hierarchy
that lets a diffusion model edit the shape point by point). The decoder maps
each latent point, with the global code, back to a surface point. A LION
checkpoint with the same contract could replace it.

Architecture (chosen for a CPU, not LION's PVCNN): a PointNet trunk (shared
per-point MLP, max-pooled to the global posterior), a local head that sees each
point's feature and the global mean, and a per-point decoder. Because the
latent points stay aligned with the input points, the reconstruction loss is
the per-point L2; ``chamfer_distance`` is the order-free metric reported.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from ugg.conventions import N_POINTS


@dataclass(frozen=True)
class ObjectVAEConfig:
    """Sizes (Table 3: N = 2048, d_g = 128, d_l = 1) and the KL weights."""

    points: int = N_POINTS
    global_dim: int = 128
    local_features: int = 1
    hidden: int = 64
    global_kl_weight: float = 1e-4
    local_kl_weight: float = 1e-4

    @property
    def local_dim(self) -> int:
        """Width of one local latent: a latent point (3) and its features (d_l)."""
        return 3 + self.local_features

    @property
    def latent_size(self) -> int:
        """Floats in one object's latent x_o = g_o ‖ l_o."""
        return self.global_dim + self.points * self.local_dim

    def to_dict(self) -> dict:
        return asdict(self)


def _mlp(*widths: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for index, (fan_in, fan_out) in enumerate(itertools.pairwise(widths)):
        layers.append(nn.Linear(fan_in, fan_out))
        if index < len(widths) - 2:
            layers.append(nn.SiLU())
    return nn.Sequential(*layers)


class ObjectVAE(nn.Module):
    """``encode`` points -> posteriors of (g_o, l_o); ``decode`` (g_o, l_o) -> points, all normalised."""

    def __init__(self, config: ObjectVAEConfig | None = None):
        super().__init__()
        self.config = c = config or ObjectVAEConfig()
        self.point_features = _mlp(3, c.hidden, 2 * c.hidden)
        self.global_head = _mlp(2 * c.hidden, 2 * c.hidden, 2 * c.global_dim)
        self.local_head = _mlp(2 * c.hidden + c.global_dim + 3, c.hidden, 2 * c.local_dim)
        self.decoder = _mlp(c.local_dim + c.global_dim, 2 * c.hidden, c.hidden, 3)
        # Start with narrow posteriors: the latents then begin as (noisy) copies of the input.
        for head, dim in ((self.global_head, c.global_dim), (self.local_head, c.local_dim)):
            nn.init.constant_(head[-1].bias[dim:], -6.0)

    def encode(self, points: torch.Tensor) -> tuple[tuple[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]:
        """Posterior (mean, log-variance) of the global code (B, d_g) and of the local latents (B, N, 3 + d_l)."""
        c = self.config
        features = self.point_features(points)
        global_mean, global_log_variance = self.global_head(features.amax(dim=1)).split(c.global_dim, dim=-1)
        context = torch.cat([features, global_mean[:, None].expand(-1, points.shape[1], -1), points], dim=-1)
        local_mean, local_log_variance = self.local_head(context).split(c.local_dim, dim=-1)
        # The latent point is the input point plus a learnt offset, as LION's local latents are.
        local_mean = local_mean + nn.functional.pad(points, (0, c.local_features))
        return (global_mean, global_log_variance.clamp(-20, 5)), (local_mean, local_log_variance.clamp(-20, 5))

    def decode(self, global_code: torch.Tensor, local_latents: torch.Tensor) -> torch.Tensor:
        """Points (B, N, 3) from g_o (B, d_g) and l_o (B, N, 3 + d_l)."""
        context = torch.cat([local_latents, global_code[:, None].expand(-1, local_latents.shape[1], -1)], dim=-1)
        return local_latents[..., :3] + self.decoder(context)

    def loss(self, points: torch.Tensor, generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict]:
        """Per-point L2 reconstruction of a posterior sample + the weighted KL terms, and the parts."""
        (g_mean, g_log_var), (l_mean, l_log_var) = self.encode(points)

        def sample(mean: torch.Tensor, log_variance: torch.Tensor) -> torch.Tensor:
            noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
            return mean + torch.exp(0.5 * log_variance) * noise

        def kl(mean: torch.Tensor, log_variance: torch.Tensor) -> torch.Tensor:
            return 0.5 * (mean.square() + log_variance.exp() - 1 - log_variance).mean()

        decoded = self.decode(sample(g_mean, g_log_var), sample(l_mean, l_log_var))
        reconstruction = (decoded - points).square().sum(-1).mean()
        global_kl, local_kl = kl(g_mean, g_log_var), kl(l_mean, l_log_var)
        c = self.config
        total = reconstruction + c.global_kl_weight * global_kl + c.local_kl_weight * local_kl
        parts = {"reconstruction": reconstruction, "global_kl": global_kl, "local_kl": local_kl}
        return total, {name: float(value.detach()) for name, value in parts.items()}

    def latent(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The posterior means (g_o, l_o): the deterministic latent the diffusion model learns on."""
        (global_mean, _), (local_mean, _) = self.encode(points)
        return global_mean, local_mean


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance between point sets (N, 3) and (M, 3): the mean
    nearest-neighbour distance from a to b plus that from b to a (same unit as the points)."""
    from scipy.spatial import cKDTree

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())
