"""The U-ViT denoiser of UGG (paper §3.3, appendix B; U-ViT, Bao et al. 2023).

One transformer predicts, for all three modalities, the schedule's
``prediction_type`` (the clean x_0 by default, or the noise ε of Algorithm 1;
``ugg.gen.config.ScheduleConfig``) from their noisy values and their own
timesteps (asynchronous timesteps, paper eq. 3):

    tokens = [t_o, t_h, t_c | g_o | M local object tokens | g_h, R, t | N_c anchors]

- timesteps: sinusoidal embedding (diffusers' ``get_timestep_embedding``) and an
  MLP, one token per modality; the timestep scale is 0..T, where 0 means "clean"
  (a fixed condition) and t >= 1 is diffusers' training index t - 1;
- the object latent x_o = g_o ‖ l_o (``ugg.gen.object_vae``): g_o is one token;
  the N local latents are grouped down to M tokens by farthest-point sampling and
  kNN (``ugg.models.pointcloud.PointTokenizer``, the project's one tokeniser) and
  the per-point prediction comes back up through ``PointUpsampler`` at the output;
- the hand x_h = g_h ‖ rot6d ‖ t: one token each;
- each of the N_c contact anchors is a token (a shared embedding: the anchors are a set);
- with ``hand_geometry`` (issue 29), the hand also enters as geometry: one token per hand keypoint
  of the current estimate (``ugg.gen.geometry``: placed by forward kinematics, with its palmar
  direction and its offset to the nearest object point, the discriminator's features from
  ``ugg.models.grasp_features`` and its Fourier position encoding), and one token of the object's
  size, so the denoiser need not learn forward kinematics or the object's extent from the latents.

Blocks are pre-norm transformer layers; U-ViT's long skips join block i of the
first half to the mirror block of the second half through a linear layer on
the concatenation. ``depth`` counts blocks as U-ViT does: depth // 2 in, one
middle, depth // 2 out.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import NamedTuple

import torch
from torch import nn

from ugg.conventions import N_CONTACTS, N_ROT6D, N_TRANSLATION
from ugg.errors import BadInput
from ugg.gen.hand_vae import HandVAEConfig
from ugg.gen.object_vae import ObjectVAEConfig

#: Index of each modality's timestep in the (B, 3) timestep tensor.
OBJECT, HAND, ANCHORS = 0, 1, 2


class Modalities(NamedTuple):
    """The diffused variables (or their noise), all normalised.

    ``object_global`` (B, d_g), ``object_local`` (B, N, 3 + d_l), ``hand``
    (B, d_h + 6 + 3) = g_h ‖ rot6d ‖ t, ``anchors`` (B, N_c, 3).
    """

    object_global: torch.Tensor
    object_local: torch.Tensor
    hand: torch.Tensor
    anchors: torch.Tensor


@dataclass(frozen=True)
class DenoiserConfig:
    """Sizes of the U-ViT (Table 3 for ``paper``: d = 512, depth 12)."""

    width: int = 128
    depth: int = 6
    heads: int = 4
    mlp_ratio: float = 4.0
    local_tokens: int = 32
    group_size: int = 32
    upsample_neighbours: int = 3
    timesteps: int = 200
    hand_latent: int = HandVAEConfig().latent
    object_global: int = ObjectVAEConfig().global_dim
    object_local: int = ObjectVAEConfig().local_dim
    anchors: int = N_CONTACTS
    #: Keypoint and object-size tokens (``GeometryInputs``); needs the joints as the hand code.
    hand_geometry: bool = False
    #: The hand's keypoints are pooled into this many tokens by attention with learned queries: the
    #: transformer's cost grows with the sequence, and 24 keypoint tokens made a grasp step 1.8x as long.
    keypoint_tokens: int = 6
    #: Octaves of the keypoints' Fourier position encoding (the discriminator's default).
    position_frequencies: int = 4

    @property
    def hand_dim(self) -> int:
        return self.hand_latent + N_ROT6D + N_TRANSLATION

    def to_dict(self) -> dict:
        return asdict(self)


class _SkipBlock(nn.Module):
    """A U-ViT output block: the long skip joined by a linear layer, then a transformer layer."""

    def __init__(self, width: int, layer: nn.Module):
        super().__init__()
        self.join = nn.Linear(2 * width, width)
        self.layer = layer

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return self.layer(self.join(torch.cat([x, skip], dim=-1)))


class ObjectTokens(NamedTuple):
    """The object's local tokens before the transformer: reusable while the object is fixed."""

    centres: torch.Tensor
    tokens: torch.Tensor


class GeometryInputs(NamedTuple):
    """What ``hand_geometry`` tokens are made of (``ugg.gen.geometry.EstimateGeometry``): keypoint features
    (B, K, 10) of the current estimate and the object's size features (B, 2)."""

    keypoints: torch.Tensor
    object_size: torch.Tensor


class UViTDenoiser(nn.Module):
    """ξ(o_{t_o}, h_{t_h}, c_{t_c}, (t_o, t_h, t_c)) -> the prediction (x_0 or ε) of every modality (``Modalities``)."""

    def __init__(self, config: DenoiserConfig | None = None, hand=None):
        """``hand`` (a ``ugg.hand.registry.Hand``) is needed with ``config.hand_geometry``: one token
        identity per keypoint of that hand."""
        from ugg.models.pointcloud import PointTokenizer, PointUpsampler

        super().__init__()
        self.config = c = config or DenoiserConfig()
        if c.hand_geometry and hand is None:
            raise BadInput("a denoiser with hand_geometry places that hand's keypoints: pass the hand")
        d = c.width
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.time_type = nn.Parameter(torch.zeros(3, d))
        self.object_global_in = nn.Linear(c.object_global, d)
        # Local latents: positions are their first three entries, features the rest.
        self.tokenizer = PointTokenizer(
            c.local_tokens, c.group_size, d, in_features=c.object_local - 3, position_scale=1.0, local_scale=0.25
        )
        self.g_h_in = nn.Linear(c.hand_latent, d)
        self.rotation_in = nn.Linear(N_ROT6D, d)
        self.translation_in = nn.Linear(N_TRANSLATION, d)
        self.anchor_in = nn.Linear(3, d)
        # Type embeddings: global object, local object, g_h, R, t, anchor.
        self.type_embedding = nn.Parameter(torch.zeros(6, d))
        nn.init.normal_(self.type_embedding, std=0.02)
        nn.init.normal_(self.time_type, std=0.02)

        def layer() -> nn.Module:
            return nn.TransformerEncoderLayer(
                d, c.heads, int(d * c.mlp_ratio), dropout=0.0, activation="gelu", batch_first=True, norm_first=True
            )

        self.in_blocks = nn.ModuleList(layer() for _ in range(c.depth // 2))
        self.mid_block = layer()
        self.out_blocks = nn.ModuleList(_SkipBlock(d, layer()) for _ in range(c.depth // 2))
        self.norm = nn.LayerNorm(d)
        self.object_global_out = nn.Linear(d, c.object_global)
        self.upsampler = PointUpsampler(
            d, c.object_local, k=c.upsample_neighbours, skip_features=c.object_local - 3, hidden=max(d // 2, 16)
        )
        self.g_h_out = nn.Linear(d, c.hand_latent)
        self.rotation_out = nn.Linear(d, N_ROT6D)
        self.translation_out = nn.Linear(d, N_TRANSLATION)
        self.anchor_out = nn.Linear(d, 3)
        # Created last and only when used: a model without them draws the same initial weights as before.
        if c.hand_geometry:
            from ugg.hand.geometry import keypoints
            from ugg.models.grasp_features import FourierPositionEncoding, keypoint_feature_count

            self.keypoint_in = nn.Linear(keypoint_feature_count(nearest=True, signed=False), d)
            self.keypoint_identity = nn.Parameter(torch.randn(len(keypoints(hand).link), d) * 0.02)
            self.position_encoding = FourierPositionEncoding(d, c.position_frequencies)
            self.keypoint_queries = nn.Parameter(torch.randn(c.keypoint_tokens, d) * 0.02)
            self.keypoint_pool = nn.MultiheadAttention(d, c.heads, batch_first=True)
            self.keypoint_norm = nn.LayerNorm(d)
            self.size_in = nn.Sequential(nn.Linear(2, d), nn.SiLU(), nn.Linear(d, d))

    def object_tokens(self, object_local: torch.Tensor) -> ObjectTokens:
        """FPS + kNN tokens of local latents (B, N, 3 + d_l); pass them back to ``forward`` to skip
        the grouping while the object stays fixed (grasp mode)."""
        centres, tokens = self.tokenizer(object_local[..., :3].contiguous(), object_local[..., 3:])
        return ObjectTokens(centres, tokens)

    def forward(
        self,
        x: Modalities,
        timesteps: torch.Tensor,
        object_tokens: ObjectTokens | None = None,
        predict_object: bool = True,
        geometry: GeometryInputs | None = None,
    ) -> Modalities:
        """Prediction (x_0 or ε, as the model was trained) of every modality for noisy ``x`` at ``timesteps`` (B, 3) on the 0..T scale.

        With ``predict_object`` False the per-point object prediction is not computed
        (returned as zeros): a mode that keeps the object fixed never uses it.
        ``geometry`` is required by (and only read by) a ``hand_geometry`` model.
        """
        c = self.config
        if c.hand_geometry and geometry is None:
            raise BadInput("this denoiser has hand_geometry tokens: pass geometry= (ugg.gen.geometry.EstimateGeometry)")
        batch = timesteps.shape[0]
        from diffusers.models.embeddings import get_timestep_embedding

        time = get_timestep_embedding(timesteps.reshape(-1).float(), c.width, flip_sin_to_cos=True, downscale_freq_shift=0)
        time_tokens = self.time_mlp(time.to(x.hand.dtype)).reshape(batch, 3, c.width) + self.time_type
        local = object_tokens if object_tokens is not None else self.object_tokens(x.object_local)
        types = self.type_embedding
        hand = x.hand
        tokens = torch.cat(
            [
                time_tokens,
                (self.object_global_in(x.object_global) + types[0])[:, None],
                local.tokens + types[1],
                (self.g_h_in(hand[:, : c.hand_latent]) + types[2])[:, None],
                (self.rotation_in(hand[:, c.hand_latent : c.hand_latent + N_ROT6D]) + types[3])[:, None],
                (self.translation_in(hand[:, c.hand_latent + N_ROT6D :]) + types[4])[:, None],
                self.anchor_in(x.anchors) + types[5],
                *self._geometry_tokens(geometry),
            ],
            dim=1,
        )
        skips = []
        for block in self.in_blocks:
            tokens = block(tokens)
            skips.append(tokens)
        tokens = self.mid_block(tokens)
        for block in self.out_blocks:
            tokens = block(tokens, skips.pop())
        tokens = self.norm(tokens)

        first_local = 4
        first_hand = first_local + c.local_tokens
        if predict_object:
            object_local = self.upsampler(
                local.centres,
                tokens[:, first_local:first_hand],
                x.object_local[..., :3].contiguous(),
                skip=x.object_local[..., 3:],
            )
        else:
            object_local = torch.zeros_like(x.object_local)
        return Modalities(
            object_global=self.object_global_out(tokens[:, 3]),
            object_local=object_local,
            hand=torch.cat(
                [
                    self.g_h_out(tokens[:, first_hand]),
                    self.rotation_out(tokens[:, first_hand + 1]),
                    self.translation_out(tokens[:, first_hand + 2]),
                ],
                dim=-1,
            ),
            anchors=self.anchor_out(tokens[:, first_hand + 3 : first_hand + 3 + c.anchors]),
        )

    def _geometry_tokens(self, geometry: GeometryInputs | None) -> list[torch.Tensor]:
        """The pooled keypoint tokens (B, keypoint_tokens, d) and the size token (B, 1, d), after the anchors;
        none without hand_geometry."""
        if not self.config.hand_geometry:
            return []
        features = geometry.keypoints
        keys = self.keypoint_norm(self.keypoint_in(features) + self.keypoint_identity + self.position_encoding(features[..., :3]))
        queries = self.keypoint_queries.expand(features.shape[0], -1, -1)
        pooled, _ = self.keypoint_pool(queries, keys, keys, need_weights=False)
        return [pooled + queries, self.size_in(geometry.object_size)[:, None]]
