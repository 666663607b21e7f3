"""Between grasps in the project's conventions and the diffusion model's latent modalities.

After the VAEs and the normalisation, each part of the latent is standardised
(``LatentStatistics``): the mean subtracted and divided by a standard deviation,
both measured once on the training data. The schedule of Table 3 keeps 18 % of
the signal's variance at t = T, so only data of unit variance make x_T's
marginal match the N(0, I) that sampling starts from; and only a latent whose
every dimension varies by about one is seen by the denoiser as a signal. Two
normalisations (``GeneratorConfig.latent_normalization``): ``pooled``, one
standard deviation per part and no mean (as Stable Diffusion scales its VAE
latents; every checkpoint before issue 29), and ``per-dimension``.

``LatentCodec`` holds the object VAE, the hand representation (the hand VAE, or
the joints themselves) and the one normalisation (``ugg.gen.normalization``): it
encodes (object points, hand pose, anchors) in metres to clean ``Modalities``
and decodes generated ones back: the joints (through the hand VAE decoder, or
directly) are clamped to the MJCF limits, rot6d is made orthonormal,
translation and anchors are scaled back to metres, and the object VAE decoder
turns (g_o, l_o) into points.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from ugg.conventions import N_ROT6D
from ugg.errors import BadInput
from ugg.gen.denoiser import Modalities
from ugg.gen.hand_vae import HandVAE, HandVAEConfig
from ugg.gen.normalization import (
    denormalize_points,
    normalize_points,
    normalize_pose,
    pose_from_normalized,
)
from ugg.gen.object_vae import ObjectVAE, ObjectVAEConfig

#: Standard deviations are floored at this: a dimension that never varies is left unscaled, not blown up.
MIN_STD = 1e-3
PARTS = ("object_global", "object_local", "hand", "anchors")


@dataclass(frozen=True)
class LatentScales:
    """The pooled divisors of checkpoints written before per-dimension statistics (``latent_scales``)."""

    object_global: float = 1.0
    object_local: float = 1.0
    hand_code: float = 1.0
    rot6d: float = 1.0
    translation: float = 1.0
    anchors: float = 1.0


@dataclass(frozen=True)
class PartStatistics:
    """Mean and standard deviation of one latent part, per entry of its last axis."""

    mean: torch.Tensor
    std: torch.Tensor

    def standardize(self, value: torch.Tensor) -> torch.Tensor:
        return (value - self.mean.to(value)) / self.std.to(value)

    def restore(self, value: torch.Tensor) -> torch.Tensor:
        return value * self.std.to(value) + self.mean.to(value)


class LatentStatistics:
    """Per-part ``PartStatistics`` of the latent (object global code (d_g), object local latents per channel
    (3 + d_l), hand (d_h + 9), anchors per coordinate (3)); saved in the generator's config."""

    def __init__(self, parts: dict[str, PartStatistics]):
        missing = set(PARTS) - set(parts)
        if missing:
            raise BadInput(f"latent statistics lack {', '.join(sorted(missing))}")
        self.parts = parts

    def __getitem__(self, part: str) -> PartStatistics:
        return self.parts[part]

    @classmethod
    def identity(cls, dims: dict[str, int]) -> LatentStatistics:
        return cls({part: PartStatistics(torch.zeros(dims[part]), torch.ones(dims[part])) for part in PARTS})

    @classmethod
    def from_scales(cls, scales: LatentScales, dims: dict[str, int], hand_code: int) -> LatentStatistics:
        """The pooled divisors as statistics with zero means: the same arithmetic as dividing by them."""
        hand = [scales.hand_code] * hand_code + [scales.rot6d] * N_ROT6D + [scales.translation] * (dims["hand"] - hand_code - N_ROT6D)
        values = {"object_global": [scales.object_global] * dims["object_global"],
                  "object_local": [scales.object_local] * dims["object_local"], "hand": hand,
                  "anchors": [scales.anchors] * dims["anchors"]}
        return cls({part: PartStatistics(torch.zeros(len(std)), torch.tensor(std, dtype=torch.float32))
                    for part, std in values.items()})

    @classmethod
    def measure(cls, x: Modalities, hand_code: int, per_dimension: bool) -> LatentStatistics:
        """The statistics of unnormalised modalities: per dimension (mean and std of each entry of the last
        axis), or pooled (``LatentScales``: one std per part, and per hand piece: code, rot6d, translation)."""
        flat = {part: getattr(x, part).double().reshape(-1, getattr(x, part).shape[-1]) for part in PARTS}
        if per_dimension:
            return cls({part: PartStatistics(value.mean(dim=0).float(), value.std(dim=0).clamp(min=MIN_STD).float())
                        for part, value in flat.items()})

        def spread(value: torch.Tensor) -> float:
            return max(float(value.std()), MIN_STD)

        hand = flat["hand"]
        scales = LatentScales(spread(flat["object_global"]), spread(flat["object_local"]), spread(hand[:, :hand_code]),
                              spread(hand[:, hand_code : hand_code + N_ROT6D]), spread(hand[:, hand_code + N_ROT6D :]),
                              spread(flat["anchors"]))
        return cls.from_scales(scales, {part: value.shape[-1] for part, value in flat.items()}, hand_code)

    def to_dict(self) -> dict[str, Any]:
        return {part: {"mean": stats.mean.tolist(), "std": stats.std.tolist()} for part, stats in self.parts.items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LatentStatistics:
        return cls({part: PartStatistics(torch.tensor(data[part]["mean"], dtype=torch.float32),
                                         torch.tensor(data[part]["std"], dtype=torch.float32)) for part in PARTS})


class LatentCodec(nn.Module):
    """The object VAE and the hand representation of one hand, used in eval mode (BatchNorm running statistics),
    and the latent statistics.

    ``hand_vae`` None means the fingers are the normalised joints themselves (``hand_representation
    "joints"``): x_h = joints ‖ rot6d ‖ t.
    """

    def __init__(self, hand, hand_vae: HandVAEConfig | None, object_vae: ObjectVAEConfig,
                 statistics: LatentStatistics | None = None):
        super().__init__()
        #: The ``ugg.hand.registry.Hand`` whose grasps this codec encodes (its joint limits, its width).
        self.hand = hand
        self.hand_vae = HandVAE(hand_vae) if hand_vae is not None else None
        self.object_vae = ObjectVAE(object_vae)
        self.statistics = statistics or LatentStatistics.identity(self.dims())
        # Frozen: the VAEs train in their own stages, and a decode must not grow a graph unless the
        # caller differentiates through its input (guided sampling).
        self.requires_grad_(False)

    @property
    def hand_code(self) -> int:
        """Width of the finger part of x_h."""
        return self.hand_vae.config.latent if self.hand_vae is not None else self.hand.n_joints

    def dims(self) -> dict[str, int]:
        c = self.object_vae.config
        return {"object_global": c.global_dim, "object_local": c.local_dim, "hand": self.hand_code + N_ROT6D + 3,
                "anchors": 3}

    # ---------------------------------------------------------------- unnormalised latents

    def raw_object(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(g_o, l_o) of object points (B, N, 3) in metres: the object VAE's posterior mean, unnormalised."""
        with torch.no_grad():
            return self.object_vae.latent(normalize_points(points))

    def raw_hand(self, pose: torch.Tensor) -> torch.Tensor:
        """Unnormalised x_h (B, d_h + 9) of poses (B, pose_dim): the finger code (the hand VAE's posterior mean, or
        the normalised joints) ‖ rot6d ‖ normalised translation."""
        joints, rot6d, translation = normalize_pose(self.hand, pose)
        if self.hand_vae is not None:
            with torch.no_grad():
                joints, _ = self.hand_vae.encode(joints)
        return torch.cat([joints, rot6d, translation], dim=-1)

    def raw_modalities(self, points: torch.Tensor, pose: torch.Tensor, anchors: torch.Tensor) -> Modalities:
        object_global, object_local = self.raw_object(points)
        return Modalities(object_global, object_local, self.raw_hand(pose), normalize_points(anchors))

    def standardize(self, x: Modalities) -> Modalities:
        return Modalities(*(self.statistics[part].standardize(getattr(x, part)) for part in PARTS))

    # ---------------------------------------------------------------- encode

    def encode_object(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised (g_o (B, d_g), l_o (B, N, 3 + d_l)) of object points (B, N, 3) in metres."""
        object_global, object_local = self.raw_object(points)
        return (self.statistics["object_global"].standardize(object_global),
                self.statistics["object_local"].standardize(object_local))

    def encode_hand(self, pose: torch.Tensor) -> torch.Tensor:
        """Normalised x_h of poses (B, pose_dim)."""
        return self.statistics["hand"].standardize(self.raw_hand(pose))

    def encode(self, points: torch.Tensor, pose: torch.Tensor, anchors: torch.Tensor) -> Modalities:
        """Clean modalities of a batch of grasps (all in metres, object frame)."""
        object_global, object_local = self.encode_object(points)
        return Modalities(object_global, object_local, self.encode_hand(pose), self.encode_anchors(anchors))

    def encode_anchors(self, anchors: torch.Tensor) -> torch.Tensor:
        return self.statistics["anchors"].standardize(normalize_points(anchors))

    # ---------------------------------------------------------------- decode (differentiable where it can be)

    def decode_hand(self, hand: torch.Tensor) -> torch.Tensor:
        """Poses (B, pose_dim) from x_h: joints (through the decoder, or directly) clamped, rot6d orthonormalised.
        Differentiable in ``hand`` (guided sampling follows gradients through it)."""
        hand = self.statistics["hand"].restore(hand)
        code = self.hand_code
        joints = self.hand_vae.decode(hand[:, :code]) if self.hand_vae is not None else hand[:, :code]
        return pose_from_normalized(self.hand, joints, hand[:, code : code + N_ROT6D], hand[:, code + N_ROT6D :])

    def object_points_of(self, object_local: torch.Tensor) -> torch.Tensor:
        """The latent points (B, N, 3) in metres of normalised local latents: the first three entries of each
        local latent are a point near the surface (the object VAE's contract), no decoder needed."""
        return denormalize_points(self.statistics["object_local"].restore(object_local)[..., :3])

    @torch.no_grad()
    def decode_object(self, object_global: torch.Tensor, object_local: torch.Tensor) -> torch.Tensor:
        """Object points (B, N, 3) in metres from a latent."""
        return denormalize_points(self.object_vae.decode(self.statistics["object_global"].restore(object_global),
                                                         self.statistics["object_local"].restore(object_local)))

    def decode_anchors(self, anchors: torch.Tensor) -> torch.Tensor:
        return denormalize_points(self.statistics["anchors"].restore(anchors))

