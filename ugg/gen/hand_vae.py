"""The hand VAE of paper §3.1 and appendix A: finger joints <-> a 64-d shape code g_h.

Encoder MLP 22 -> 32 -> 64 and decoder 64 -> 32 -> 22, with BatchNorm and ReLU
between the two linear layers (Table 3: k = 22, d_h = 64). The encoder's last
layer has two heads of width 64 (the posterior mean and log-variance); the
decoder is a factorial Gaussian with fixed variance, so its loss is L2.
Joints enter and leave normalised to [-1, 1] (``ugg.gen.normalization``): the
code depends on the finger shape only, never on the rigid placement.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn



@dataclass(frozen=True)
class HandVAEConfig:
    """Sizes and loss weight of the hand VAE (the paper's; no preset changes them)."""

    #: The hand's joints (``GeneratorConfig`` checks them against its hand); 22, the ShadowHand's, in
    #: every config written before hands were recorded.
    joints: int = 22
    hidden: int = 32
    latent: int = 64
    kl_weight: float = 1e-3

    def to_dict(self) -> dict:
        return asdict(self)


class HandVAE(nn.Module):
    """``encode`` normalised joints (B, 22) -> (mean, log-variance) (B, 64); ``decode`` a code -> joints."""

    def __init__(self, config: HandVAEConfig | None = None):
        super().__init__()
        self.config = config or HandVAEConfig()
        c = self.config
        self.encoder = nn.Sequential(nn.Linear(c.joints, c.hidden), nn.BatchNorm1d(c.hidden), nn.ReLU())
        self.mean_head = nn.Linear(c.hidden, c.latent)
        self.log_variance_head = nn.Linear(c.hidden, c.latent)
        self.decoder = nn.Sequential(
            nn.Linear(c.latent, c.hidden), nn.BatchNorm1d(c.hidden), nn.ReLU(), nn.Linear(c.hidden, c.joints)
        )

    def encode(self, joints: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        hidden = self.encoder(joints)
        return self.mean_head(hidden), self.log_variance_head(hidden).clamp(-20.0, 10.0)

    def decode(self, code: torch.Tensor) -> torch.Tensor:
        return self.decoder(code)

    def loss(self, joints: torch.Tensor, generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict]:
        """The VAE objective on normalised joints (B, 22): L2 reconstruction (mean over joints)
        + ``kl_weight`` × KL to N(0, I) (mean over latent dimensions), and the parts for the log."""
        mean, log_variance = self.encode(joints)
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
        code = mean + torch.exp(0.5 * log_variance) * noise
        reconstruction = (self.decode(code) - joints).square().mean()
        kl = 0.5 * (mean.square() + log_variance.exp() - 1 - log_variance).mean()
        total = reconstruction + self.config.kl_weight * kl
        return total, {"reconstruction": float(reconstruction.detach()), "kl": float(kl.detach())}
