"""Between grasps in the project's conventions and the diffusion model's latent modalities.

After the VAEs and the normalisation, each part of the latent is divided by a
scale (``LatentScales``, the pooled standard deviation of that part over the
training data, as Stable Diffusion scales its VAE latents): the schedule of
Table 3 keeps 18 % of the signal's variance at t = T, so only data of unit
variance make x_T's marginal match the N(0, I) that sampling starts from.

``LatentCodec`` holds the two VAEs and the one normalisation
(``ugg.gen.normalization``): it encodes (object points, hand pose, anchors) in
metres to clean ``Modalities`` and decodes generated ones back: the hand VAE
decoder gives the joints (clamped to the MJCF limits), rot6d is made
orthonormal, translation and anchors are scaled back to metres, and the object
VAE decoder turns (g_o, l_o) into points.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from ugg.conventions import N_ROT6D
from ugg.gen.denoiser import Modalities
from ugg.gen.hand_vae import HandVAE, HandVAEConfig
from ugg.gen.normalization import (
    denormalize_points,
    normalize_points,
    normalize_pose,
    pose_from_normalized,
)
from ugg.gen.object_vae import ObjectVAE, ObjectVAEConfig


class LatentScales(NamedTuple):
    """Divisors of each latent part (1.0: unscaled); saved in the generator's config."""

    object_global: float = 1.0
    object_local: float = 1.0
    hand_code: float = 1.0
    rot6d: float = 1.0
    translation: float = 1.0
    anchors: float = 1.0

    @classmethod
    def measure(cls, x: Modalities, hand_latent: int) -> LatentScales:
        """Pooled standard deviations of each part of unscaled modalities (floored at 1e-3)."""

        def spread(value: torch.Tensor) -> float:
            return max(float(value.double().std()), 1e-3)

        hand = x.hand
        return cls(
            spread(x.object_global),
            spread(x.object_local),
            spread(hand[:, :hand_latent]),
            spread(hand[:, hand_latent : hand_latent + N_ROT6D]),
            spread(hand[:, hand_latent + N_ROT6D :]),
            spread(x.anchors),
        )


class LatentCodec(nn.Module):
    """The hand VAE and the object VAE, used in eval mode (BatchNorm running statistics), and the scales."""

    def __init__(self, hand_vae: HandVAEConfig, object_vae: ObjectVAEConfig, scales: LatentScales | None = None):
        super().__init__()
        self.hand_vae = HandVAE(hand_vae)
        self.object_vae = ObjectVAE(object_vae)
        self.scales = scales or LatentScales()

    def _hand_scales(self, like: torch.Tensor) -> torch.Tensor:
        s, latent = self.scales, self.hand_vae.config.latent
        parts = [s.hand_code] * latent + [s.rot6d] * N_ROT6D + [s.translation] * (like.shape[-1] - latent - N_ROT6D)
        return torch.tensor(parts, dtype=like.dtype, device=like.device)

    @torch.no_grad()
    def encode_object(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Scaled (g_o (B, d_g), l_o (B, N, 3 + d_l)) of object points (B, N, 3) in metres."""
        object_global, object_local = self.object_vae.latent(normalize_points(points))
        return object_global / self.scales.object_global, object_local / self.scales.object_local

    @torch.no_grad()
    def encode_hand(self, pose: torch.Tensor) -> torch.Tensor:
        """Scaled x_h = g_h ‖ rot6d ‖ t (B, d_h + 9) of poses (B, 31): g_h is the posterior mean."""
        joints, rot6d, translation = normalize_pose(pose)
        code, _ = self.hand_vae.encode(joints)
        hand = torch.cat([code, rot6d, translation], dim=-1)
        return hand / self._hand_scales(hand)

    @torch.no_grad()
    def encode(self, points: torch.Tensor, pose: torch.Tensor, anchors: torch.Tensor) -> Modalities:
        """Clean modalities of a batch of grasps (all in metres, object frame)."""
        object_global, object_local = self.encode_object(points)
        return Modalities(object_global, object_local, self.encode_hand(pose), self.encode_anchors(anchors))

    def encode_anchors(self, anchors: torch.Tensor) -> torch.Tensor:
        return normalize_points(anchors) / self.scales.anchors

    @torch.no_grad()
    def decode_hand(self, hand: torch.Tensor) -> torch.Tensor:
        """Poses (B, 31) from x_h: joints through the decoder and clamped, rot6d orthonormalised."""
        latent = self.hand_vae.config.latent
        hand = hand * self._hand_scales(hand)
        joints = self.hand_vae.decode(hand[:, :latent])
        return pose_from_normalized(joints, hand[:, latent : latent + N_ROT6D], hand[:, latent + N_ROT6D :])

    @torch.no_grad()
    def decode_object(self, object_global: torch.Tensor, object_local: torch.Tensor) -> torch.Tensor:
        """Object points (B, N, 3) in metres from a latent."""
        s = self.scales
        return denormalize_points(self.object_vae.decode(object_global * s.object_global, object_local * s.object_local))

    def decode_anchors(self, anchors: torch.Tensor) -> torch.Tensor:
        return denormalize_points(anchors * self.scales.anchors)
