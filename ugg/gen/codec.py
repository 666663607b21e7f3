"""Between grasps in the project's conventions and the diffusion model's latent modalities.

``LatentCodec`` holds the two VAEs and the one normalisation
(``ugg.gen.normalization``): it encodes (object points, hand pose, anchors) in
metres to clean ``Modalities`` and decodes generated ones back: the hand VAE
decoder gives the joints (clamped to the MJCF limits), rot6d is made
orthonormal, translation and anchors are scaled back to metres, and the object
VAE decoder turns (g_o, l_o) into points.
"""

from __future__ import annotations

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


class LatentCodec(nn.Module):
    """The hand VAE and the object VAE, used in eval mode (BatchNorm running statistics)."""

    def __init__(self, hand_vae: HandVAEConfig, object_vae: ObjectVAEConfig):
        super().__init__()
        self.hand_vae = HandVAE(hand_vae)
        self.object_vae = ObjectVAE(object_vae)

    @torch.no_grad()
    def encode_object(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(g_o (B, d_g), l_o (B, N, 3 + d_l)) of object points (B, N, 3) in metres."""
        return self.object_vae.latent(normalize_points(points))

    @torch.no_grad()
    def encode_hand(self, pose: torch.Tensor) -> torch.Tensor:
        """x_h = g_h ‖ rot6d ‖ t (B, d_h + 9) of poses (B, 31): g_h is the posterior mean."""
        joints, rot6d, translation = normalize_pose(pose)
        code, _ = self.hand_vae.encode(joints)
        return torch.cat([code, rot6d, translation], dim=-1)

    @torch.no_grad()
    def encode(self, points: torch.Tensor, pose: torch.Tensor, anchors: torch.Tensor) -> Modalities:
        """Clean modalities of a batch of grasps (all in metres, object frame)."""
        object_global, object_local = self.encode_object(points)
        return Modalities(object_global, object_local, self.encode_hand(pose), normalize_points(anchors))

    @torch.no_grad()
    def decode_hand(self, hand: torch.Tensor) -> torch.Tensor:
        """Poses (B, 31) from x_h: joints through the decoder and clamped, rot6d orthonormalised."""
        latent = self.hand_vae.config.latent
        joints = self.hand_vae.decode(hand[:, :latent])
        return pose_from_normalized(joints, hand[:, latent : latent + N_ROT6D], hand[:, latent + N_ROT6D :])

    @torch.no_grad()
    def decode_object(self, object_global: torch.Tensor, object_local: torch.Tensor) -> torch.Tensor:
        """Object points (B, N, 3) in metres from a latent."""
        return denormalize_points(self.object_vae.decode(object_global, object_local))

    @staticmethod
    def decode_anchors(anchors: torch.Tensor) -> torch.Tensor:
        return denormalize_points(anchors)
