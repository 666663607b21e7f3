"""The physics discriminator (paper §3.4, appendix B.4): will this grasp hold in the simulator?

Tokens: the object point cloud by farthest-point sampling + kNN grouping
(:class:`ugg.models.pointcloud.PointTokenizer`), the hand pose as three tokens
(joints, rotation, translation) each from its own linear layer, and the contact
anchors as tokens where a row has them. Two pre-norm attention blocks (as in
U-ViT) mix the sequence; object tokens and hand tokens are pooled separately,
concatenated, and an MLP gives two logits, trained with cross-entropy (eq. 4):
logit 1 is "success".

One addition to the paper's description: every token that has a place (object
centres, the palm translation, anchors) also gets the same Fourier-feature
position encoding, so attention can compare places across token types. Without
it the synthetic "palm within 3 cm of the surface" rule stayed near AUC 0.6
after 8 epochs; with it, 0.94 (tests/disc/test_train.py sizes).

A second (``hand_geometry``): the three pose tokens leave the network to learn
the hand's forward kinematics from a few thousand rows before it can tell where
the fingers are relative to the object. With ``"keypoints"`` the hand also
enters as its geometry: one token per point of :func:`ugg.hand.geometry.keypoints`
(palm origin, primitive centres, fingertips) placed by :func:`ugg.hand.forward_kinematics`,
with the same position encoding and the point's palmar direction;
``"keypoints-nearest"`` adds each point's offset to the nearest object point
(and its length), the nearness a grasp is made of; ``"keypoints-signed"`` adds,
per keypoint, its signed distance along that nearest point's outward normal
(negative: locally inside the surface), which the distance alone cannot tell
from just outside; only this variant reads the catalogue's normals
(``forward(..., normals=)``) and is the default (held-out AUC 0.876 against
0.832 for ``"keypoints-nearest"``, benchmarks/README.md). ``"pose"`` is the paper's
three tokens only, the model of every checkpoint written before the field
existed.

Inputs are in the scaled object frame, metres (DESIGN §3). The model
normalises them itself so the object's scale reaches the network as geometry,
not as an input range: positions (points, anchors, the hand translation) are
divided by ``TRANSLATION_RANGE_M`` (the paper's [-0.3, 0.3] -> [-1, 1]), offsets
within a point group by ``local_scale_m``, and joints are mapped to [-1, 1] by
the MJCF limits of :mod:`ugg.hand`, the one source of the limits.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ugg.conventions import (
    N_CONTACTS,
    N_ROT6D,
    N_TRANSLATION,
    POSE_JOINTS,
    POSE_ROT6D,
    POSE_TRANSLATION,
    TRANSLATION_RANGE_M,
)
from ugg.errors import BadInput
from ugg.models.checkpoint import (
    CONFIG_FILE,
    WEIGHTS_FILE,
    CheckpointError,
    atomic_write_bytes,
    checkpoint_files,
    load_checkpoint,
    load_checkpoint_files,
)
from ugg.models.grasp_features import FourierPositionEncoding, keypoint_feature_count, keypoint_features
from ugg.models.pointcloud import PointGrouping, PointTokenizer

#: ``kind`` of a discriminator checkpoint (``ugg.models.checkpoint``).
CHECKPOINT_KIND = "physics-discriminator"

#: ``DiscriminatorConfig.hand_geometry`` values: the three pose tokens only; plus hand keypoint
#: tokens; plus, per keypoint, its offset to the nearest object point; plus its signed distance along
#: that point's outward normal.
HAND_POSE_TOKENS = "pose"
HAND_KEYPOINTS = "keypoints"
HAND_KEYPOINTS_NEAREST = "keypoints-nearest"
HAND_KEYPOINTS_SIGNED = "keypoints-signed"
HAND_GEOMETRIES = (HAND_POSE_TOKENS, HAND_KEYPOINTS, HAND_KEYPOINTS_NEAREST, HAND_KEYPOINTS_SIGNED)

#: What a stored config that lacks a key meant: the behaviour of the code before the key was
#: added, so every checkpoint written earlier loads and scores as it did.
_STORED_CONFIG_DEFAULTS = {"hand_geometry": HAND_POSE_TOKENS, "hand": "shadow"}


@dataclass(frozen=True)
class DiscriminatorConfig:
    """Sizes of the discriminator; defaults are CPU-sized (the official code used width 128, depth 2, 4 heads)."""

    width: int = 64
    depth: int = 2
    heads: int = 4
    mlp_ratio: float = 2.0
    #: Object tokens (FPS centres) and points per kNN group.
    n_centres: int = 64
    group_size: int = 16
    #: Offsets inside a point group are divided by this (metres) to be of order one.
    local_scale_m: float = 0.02
    #: Positions are divided by this (metres): the paper's translation range.
    position_scale_m: float = TRANSLATION_RANGE_M
    #: Octaves of the Fourier position encoding shared by object centres, palm and anchors:
    #: the highest resolves about position_scale_m / 2**position_frequencies (2 cm at 4).
    position_frequencies: int = 4
    #: Seed of the weight initialisation.
    init_seed: int = 0
    #: How the hand enters (one of ``HAND_GEOMETRIES``, see the module docstring). A stored
    #: config without this key is ``"pose"`` (:meth:`from_dict`).
    hand_geometry: str = HAND_KEYPOINTS_SIGNED
    #: The registered hand (``ugg.hand.registry``) whose grasps it scores: it sizes the joint token and
    #: the keypoints. A stored config without this key is the ShadowHand's.
    hand: str = "shadow"

    def __post_init__(self) -> None:
        if self.hand_geometry not in HAND_GEOMETRIES:
            raise BadInput(f"hand_geometry must be one of {', '.join(HAND_GEOMETRIES)}, got {self.hand_geometry!r}")

    @property
    def needs_normals(self) -> bool:
        """Whether the model reads the object's outward normals (``forward(..., normals=)``)."""
        return self.hand_geometry == HAND_KEYPOINTS_SIGNED

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> DiscriminatorConfig:
        """The config a checkpoint stored: a key it lacks means what it meant when it was written
        (``hand_geometry``: ``"pose"``), so older checkpoints score as before; keys this version
        does not know (a config from other code) are refused."""
        return cls.with_overrides({**_STORED_CONFIG_DEFAULTS, **values})

    @classmethod
    def with_overrides(cls, values: dict[str, Any]) -> DiscriminatorConfig:
        """This version's defaults with ``values`` in their place (what a new training run builds);
        keys this version does not know are refused."""
        known = {field.name for field in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise BadInput(f"unknown discriminator config key(s): {', '.join(unknown)}")
        return cls(**values)


class _AttentionBlock(nn.Module):
    """Pre-norm self-attention + MLP with residuals (the U-ViT block without time tokens)."""

    def __init__(self, width: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.attention_norm = nn.LayerNorm(width)
        self.attention = nn.MultiheadAttention(width, heads, batch_first=True)
        self.mlp_norm = nn.LayerNorm(width)
        hidden = round(width * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(width, hidden), nn.GELU(), nn.Linear(hidden, width))

    def forward(self, tokens: torch.Tensor, padding: torch.Tensor) -> torch.Tensor:
        normed = self.attention_norm(tokens)
        attended, _ = self.attention(normed, normed, normed, key_padding_mask=padding, need_weights=False)
        tokens = tokens + attended
        return tokens + self.mlp(self.mlp_norm(tokens))


class PhysicsDiscriminator(nn.Module):
    """``forward(points (B,N,3), hand_pose (B,31), anchors (B,5,3), anchor_mask (B,), normals=(B,N,3)) -> logits (B, 2)``."""

    def __init__(self, config: DiscriminatorConfig | None = None) -> None:
        super().__init__()
        self.config = config or DiscriminatorConfig()
        config = self.config
        from ugg.hand.registry import get_hand

        hand = get_hand(config.hand)
        JOINT_LOWER, JOINT_UPPER = hand.joint_lower, hand.joint_upper

        # Not persistent: the limits come from the installed MJCF, never from a checkpoint.
        self.register_buffer("joint_lower", torch.tensor(JOINT_LOWER, dtype=torch.float32), persistent=False)
        self.register_buffer("joint_upper", torch.tensor(JOINT_UPPER, dtype=torch.float32), persistent=False)
        width = config.width
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.init_seed)
            self.tokenizer = PointTokenizer(
                n_centres=config.n_centres,
                k=config.group_size,
                width=width,
                position_scale=config.position_scale_m,
                local_scale=config.local_scale_m,
            )
            self.joints_embedding = nn.Linear(hand.n_joints, width)
            self.rotation_embedding = nn.Linear(N_ROT6D, width)
            self.translation_embedding = nn.Linear(N_TRANSLATION, width)
            self.anchor_embedding = nn.Linear(3, width)
            self.position_encoding = FourierPositionEncoding(width, config.position_frequencies)
            # One learned vector per token type (object, joints, rotation, translation, anchor).
            self.type_embedding = nn.Parameter(torch.randn(5, width) * 0.02)
            self.blocks = nn.ModuleList(
                _AttentionBlock(width, config.heads, config.mlp_ratio) for _ in range(config.depth)
            )
            self.output_norm = nn.LayerNorm(width)
            self.head = nn.Sequential(nn.Linear(2 * width, width), nn.GELU(), nn.Linear(width, 2))
            # Created last and only when used: a "pose" model draws the same initial weights, and has
            # the same state dict, as before hand_geometry existed.
            if config.hand_geometry != HAND_POSE_TOKENS:
                from ugg.hand.geometry import keypoints

                # Position (3) and palmar direction (3); the nearest object point's offset (3) and distance (1);
                # the signed distance along that point's normal (1).
                features = keypoint_feature_count(
                    nearest=config.hand_geometry != HAND_KEYPOINTS, signed=config.hand_geometry == HAND_KEYPOINTS_SIGNED
                )
                self.keypoint_embedding = nn.Linear(features, width)
                # Which keypoint a token is (the tokens are otherwise alike): also its token type.
                self.keypoint_identity = nn.Parameter(torch.randn(len(keypoints(hand).link), width) * 0.02)

    def forward(
        self,
        points: torch.Tensor,
        hand_pose: torch.Tensor,
        anchors: torch.Tensor | None = None,
        anchor_mask: torch.Tensor | None = None,
        grouping: PointGrouping | None = None,
        normals: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Two logits per row (index 1 = success).

        ``anchors`` ``(B, 5, 3)`` are used only in rows where ``anchor_mask``
        ``(B,)`` is true; with ``anchors=None`` no row has anchors.
        ``grouping`` is :meth:`group` of ``points``, for callers that reuse it.
        ``normals`` ``(B, N, 3)``, the outward unit normals at ``points``, are
        required where ``config.needs_normals`` and ignored elsewhere.
        """
        batch = points.shape[0]
        pose_dim = N_TRANSLATION + N_ROT6D + self.joint_lower.shape[0]
        if hand_pose.shape != (batch, pose_dim):
            raise BadInput(f"hand_pose must be ({batch}, {pose_dim}), got {tuple(hand_pose.shape)}")
        if self.config.needs_normals and (normals is None or normals.shape != points.shape):
            shape = None if normals is None else tuple(normals.shape)
            raise BadInput(f"hand_geometry {self.config.hand_geometry!r} needs normals {tuple(points.shape)}, got {shape}")
        if anchors is None:
            anchors = points.new_zeros(batch, N_CONTACTS, 3)
            anchor_mask = torch.zeros(batch, dtype=torch.bool, device=points.device)
        elif anchor_mask is None:
            anchor_mask = torch.ones(batch, dtype=torch.bool, device=points.device)
        scale = self.config.position_scale_m
        centres, object_tokens = self.tokenizer(points, grouping=grouping)
        object_tokens = object_tokens + self.type_embedding[0] + self.position_encoding(centres / scale)
        translation = hand_pose[:, POSE_TRANSLATION] / scale
        joints = 2.0 * (hand_pose[:, POSE_JOINTS] - self.joint_lower) / (self.joint_upper - self.joint_lower) - 1.0
        hand_tokens = torch.stack(
            [
                self.joints_embedding(joints) + self.type_embedding[1],
                self.rotation_embedding(hand_pose[:, POSE_ROT6D]) + self.type_embedding[2],
                self.translation_embedding(translation) + self.type_embedding[3] + self.position_encoding(translation),
            ],
            dim=1,
        )
        if self.config.hand_geometry != HAND_POSE_TOKENS:
            hand_tokens = torch.cat([hand_tokens, self._keypoint_tokens(points, hand_pose, normals)], dim=1)
        # Rows without anchors get zeroed anchors, masked out of attention and pooling.
        anchors = torch.where(anchor_mask.view(-1, 1, 1), anchors, torch.zeros_like(anchors))
        anchor_tokens = (
            self.anchor_embedding(anchors / scale) + self.type_embedding[4] + self.position_encoding(anchors / scale)
        )
        tokens = torch.cat([object_tokens, hand_tokens, anchor_tokens], dim=1)
        n_object, n_hand = object_tokens.shape[1], hand_tokens.shape[1]
        padding = torch.zeros(batch, tokens.shape[1], dtype=torch.bool, device=points.device)
        padding[:, n_object + n_hand :] = ~anchor_mask.view(-1, 1)
        for block in self.blocks:
            tokens = block(tokens, padding)
        tokens = self.output_norm(tokens)
        object_pooled = tokens[:, :n_object].amax(dim=1)
        # Hand pooling: mean over the hand's tokens (pose, keypoints) and the row's anchors, if any.
        keep = (~padding[:, n_object:]).to(tokens.dtype).unsqueeze(-1)
        hand_pooled = (tokens[:, n_object:] * keep).sum(dim=1) / keep.sum(dim=1)
        return self.head(torch.cat([object_pooled, hand_pooled], dim=-1))

    def _keypoint_tokens(
        self, points: torch.Tensor, hand_pose: torch.Tensor, normals: torch.Tensor | None
    ) -> torch.Tensor:
        """One token per hand keypoint ``(B, K, width)``: its features (:func:`keypoint_features`),
        which keypoint it is, and the shared position encoding of where it is."""
        from ugg.hand.registry import get_hand

        features = keypoint_features(
            points,
            hand_pose,
            hand=get_hand(self.config.hand),
            nearest=self.config.hand_geometry in (HAND_KEYPOINTS_NEAREST, HAND_KEYPOINTS_SIGNED),
            normals=normals if self.config.needs_normals else None,
            position_scale_m=self.config.position_scale_m,
            local_scale_m=self.config.local_scale_m,
        )
        return (
            self.keypoint_embedding(features) + self.keypoint_identity + self.position_encoding(features[..., :3])
        )

    def group(self, points: torch.Tensor) -> PointGrouping:
        """The object tokenizer's FPS + kNN grouping of ``points (B, N, 3)`` (depends on coordinates only)."""
        return self.tokenizer.group(points)

    def success_probability(self, *args: Any, **kwargs: Any) -> torch.Tensor:
        """Softmax probability of class 1 (success), ``(B,)``; arguments as for ``forward``."""
        return torch.softmax(self(*args, **kwargs), dim=-1)[:, 1]


def discriminator_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Eq. 4: two-class cross-entropy, labels 1 = success, 0 = failure; mean over the batch."""
    return nn.functional.cross_entropy(logits, labels)


def discriminator_checkpoint_files(
    model: PhysicsDiscriminator,
    *,
    metrics: dict[str, Any] | None = None,
    data_digests: dict[str, Any] | None = None,
    train_config: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, bytes]:
    """The checkpoint files of ``model``: its weights and a config.json whose ``config`` is
    ``{"model": DiscriminatorConfig, "train": train_config}``; ``extra`` adds top-level keys
    (a command line, the split, the objects held out)."""
    from ugg.hand.registry import get_hand

    document = {
        "kind": CHECKPOINT_KIND,
        "hand": get_hand(model.config.hand).identity,
        "config": {"model": model.config.to_dict(), "train": train_config or {}},
        "metrics": metrics or {},
        "data_digests": data_digests or {},
        **(extra or {}),
    }
    return checkpoint_files(model.state_dict(), document)


def discriminator_from_checkpoint_files(
    weights: bytes, config: bytes, source: str
) -> tuple[PhysicsDiscriminator, dict[str, Any]]:
    """``(model in eval mode, config document)`` from a checkpoint's bytes; :class:`CheckpointError` if untrusted."""
    tensors, document = load_checkpoint_files(weights, config, source, CHECKPOINT_KIND)
    return _model_from(tensors, document, source), document


def save_discriminator(directory: str | os.PathLike, model: PhysicsDiscriminator, **fields: Any) -> dict[str, Any]:
    """Write ``model`` as a checkpoint folder (atomic per file); ``fields`` as for :func:`discriminator_checkpoint_files`."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    files = discriminator_checkpoint_files(model, **fields)
    for name in (WEIGHTS_FILE, CONFIG_FILE):
        atomic_write_bytes(directory / name, files[name])
    return json.loads(files[CONFIG_FILE])


def load_discriminator(directory: str | os.PathLike) -> tuple[PhysicsDiscriminator, dict[str, Any]]:
    """``(model in eval mode, config document)`` from a checkpoint folder (local, or a store URI: ``load_checkpoint``)."""
    tensors, document = load_checkpoint(directory, CHECKPOINT_KIND)
    return _model_from(tensors, document, str(directory)), document


def _model_from(tensors: dict[str, torch.Tensor], document: dict[str, Any], source: str) -> PhysicsDiscriminator:
    try:
        config = DiscriminatorConfig.from_dict(document["config"]["model"])
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"{source}/{CONFIG_FILE}", f"bad model config ({error})") from None
    model = PhysicsDiscriminator(config)
    try:
        model.load_state_dict(tensors, strict=True)
    except RuntimeError as error:
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise CheckpointError(f"{source}/{WEIGHTS_FILE}", f"weights do not fit the model config ({reason})") from None
    return model.eval()
