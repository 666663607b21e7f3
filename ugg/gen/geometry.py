"""The hand's geometry in the denoiser's current estimate: the inputs of its ``hand_geometry`` tokens.

At a noisy x_t the denoiser does not yet know the grasp, but the linear
estimate of the clean value from x_t alone, x̃_0 = √ᾱ_t x_t in the
standardised latent (the posterior mean when x_0 has zero mean and unit
variance per dimension), is a pose; at t = 0 it is the clean value itself.
``EstimateGeometry`` decodes that estimate, places the hand's keypoints by
forward kinematics and measures each one's offset to the nearest point of the
object's estimate (the local latents' points, ``LatentCodec.object_points_of``),
with the discriminator's features (``ugg.models.grasp_features.keypoint_features``,
the one implementation), and the object's size (the RMS radius of those points).
Nothing here is learned; it is computed without gradients.
"""

from __future__ import annotations

import torch

from ugg.conventions import TRANSLATION_RANGE_M
from ugg.gen.codec import LatentCodec
from ugg.gen.denoiser import HAND, OBJECT, GeometryInputs, Modalities
from ugg.models.grasp_features import keypoint_features

#: Keypoint offsets to the nearest object point are divided by this (the discriminator's local scale).
LOCAL_SCALE_M = 0.02
#: The object's RMS radius is divided by this and floored at ``MIN_SIZE`` before its logarithm.
SIZE_SCALE_M = 0.1
MIN_SIZE = 0.05


class EstimateGeometry:
    """``(x_t, timesteps (B, 3) on the 0..T scale) -> GeometryInputs`` for a codec and a noise schedule."""

    def __init__(self, codec: LatentCodec, scheduler):
        self.codec = codec
        alphas = torch.as_tensor(scheduler.alphas_cumprod, dtype=torch.float64)
        # Index t on the model's 0..T scale: 0 is clean (signal 1), t >= 1 diffusers' index t - 1.
        self.signal = torch.cat([torch.ones(1, dtype=torch.float64), alphas.sqrt()]).float()

    @torch.no_grad()
    def __call__(self, x: Modalities, timesteps: torch.Tensor) -> GeometryInputs:
        signal = self.signal.to(x.hand.device)
        hand_signal = signal[timesteps[:, HAND]].to(x.hand.dtype)[:, None]
        object_signal = signal[timesteps[:, OBJECT]].to(x.hand.dtype)[:, None, None]
        pose = self.codec.decode_hand(hand_signal * x.hand)
        points = self.codec.object_points_of(object_signal * x.object_local)
        features = keypoint_features(points, pose, hand=self.codec.hand, nearest=True, position_scale_m=TRANSLATION_RANGE_M,
                                     local_scale_m=LOCAL_SCALE_M)
        radius = points.square().sum(dim=-1).mean(dim=-1).sqrt()
        size = (radius / SIZE_SCALE_M).clamp(min=MIN_SIZE)
        return GeometryInputs(features, torch.stack([size, size.log()], dim=-1))
