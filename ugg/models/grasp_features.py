"""Where the hand is relative to the object, as network inputs: one implementation for the
physics discriminator (``ugg.disc.model``) and the UGG denoiser (``ugg.gen.denoiser``).

- ``FourierPositionEncoding``: Fourier features of a normalised position through an MLP, one
  encoder for every token that has a place, so attention can compare places across token types;
- ``keypoint_features``: the hand's keypoints (:func:`ugg.hand.geometry.keypoints`) placed by
  forward kinematics, their palmar directions and, optionally, each keypoint's offset to the
  nearest object point and its signed height along that point's normal.

The discriminator went from held-out AUC 0.72 to 0.88 when it was given these instead of the
pose's three linear tokens (benchmarks/README.md, "The hand as geometry"); the denoiser gets the
same features of its current estimate, so neither network must learn forward kinematics from a
few thousand rows.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ugg.conventions import TRANSLATION_RANGE_M
from ugg.errors import BadInput


class FourierPositionEncoding(nn.Module):
    """``positions (..., 3)`` (normalised, of order one) -> ``(..., width)``: the positions with the sines and
    cosines of ``n_frequencies`` octaves (π·2^k), through a two-layer MLP."""

    def __init__(self, width: int, n_frequencies: int) -> None:
        super().__init__()
        # Not persistent: a function of the config, never read from a checkpoint.
        self.register_buffer("frequencies", math.pi * 2.0 ** torch.arange(n_frequencies), persistent=False)
        self.mlp = nn.Sequential(nn.Linear(3 + 6 * n_frequencies, width), nn.GELU(), nn.Linear(width, width))

    def forward(self, positions: torch.Tensor) -> torch.Tensor:
        angles = (positions.unsqueeze(-1) * self.frequencies.to(positions.dtype)).flatten(-2)
        return self.mlp(torch.cat([positions, angles.sin(), angles.cos()], dim=-1))


def keypoint_feature_count(nearest: bool, signed: bool) -> int:
    """F of :func:`keypoint_features`: 6, 10 with ``nearest``, 11 with the signed height too."""
    return 6 + (4 if nearest else 0) + (1 if signed else 0)


def keypoint_features(
    points: torch.Tensor,
    hand_pose: torch.Tensor,
    *,
    hand,
    nearest: bool,
    normals: torch.Tensor | None = None,
    position_scale_m: float = TRANSLATION_RANGE_M,
    local_scale_m: float = 0.02,
) -> torch.Tensor:
    """Features ``(B, K, F)`` (F = 6, 10 with ``nearest``, 11 with ``normals``) of the
    :func:`ugg.hand.geometry.keypoints` of ``hand``'s poses ``(B, hand.pose_dim)`` (a ``ugg.hand.registry.Hand``).

    Per keypoint: its position placed by forward kinematics, divided by
    ``position_scale_m`` (3); its part's palmar direction (3); with ``nearest``,
    the offset from it to the nearest of ``points`` ``(B, N, 3)`` and that
    offset's length, both divided by ``local_scale_m`` (4); with ``normals``
    ``(B, N, 3)`` (outward, at ``points``; needs ``nearest``), the keypoint's
    height above that nearest point along its normal, ``(keypoint - point) .
    normal``, divided by ``local_scale_m`` (1): negative where the keypoint is
    locally inside the surface. Differentiable in the pose and the points.
    """
    if normals is not None and not nearest:
        raise BadInput("the signed distance (normals) is measured to the nearest point: pass nearest=True")
    from ugg.hand.geometry import keypoints, points_in_world
    from ugg.hand.kinematics import forward_kinematics
    positions, facing = points_in_world(forward_kinematics(hand, hand_pose), keypoints(hand))
    features = [positions / position_scale_m, facing]
    if nearest:
        # Exact differences, not the matrix-product shortcut: its rounding at millimetres could
        # pick another nearest point depending on the batch.
        distances = torch.cdist(positions, points, compute_mode="donot_use_mm_for_euclid_dist")
        closest = distances.argmin(dim=-1, keepdim=True).expand(-1, -1, 3)
        offsets = (torch.gather(points, 1, closest) - positions) / local_scale_m
        features += [offsets, offsets.norm(dim=-1, keepdim=True)]
        if normals is not None:
            # The offset points from the keypoint to the surface: its negation is the keypoint's height.
            heights = -(offsets * torch.gather(normals, 1, closest)).sum(dim=-1, keepdim=True)
            features.append(heights)
    return torch.cat(features, dim=-1)
