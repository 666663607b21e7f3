"""Guided sampling (issue 29, lever 1): each reverse step follows an energy's gradient on its predicted x_0.

A model that predicts x_0 gives, at every reverse step, a full grasp x̂_0. Before
the scheduler steps towards it, ``EnergyGuidance`` moves x̂_0 (the hand and the
anchors, in the standardised latent) down the gradient of

    E = ω_pen L_pen + ω_joint L_joint + ω_cont L_cont + ω_cont L_surface,

the test-time adaptation's terms of the decoded grasp (``ugg.gen.tta.TTALoss``:
the object points inside the hand, the joints beyond their limits, each anchor's
distance to the hand) plus each anchor's distance to the nearest object point,
so the anchors are pulled onto the surface and the hand onto the anchors while
the sample is still being formed. ``DiscriminatorGuidance`` is classifier guidance
with the physics discriminator: E = −log p(success) of the decoded grasp (its
anchors included), ``disc_weight`` times. The step is ``guide_scale`` times the
gradient of their sum in latent units, taken at every reverse step from the
``guide_from``-th on; the last reverse step lands on the guided x̂_0 itself, so
guidance ends where a first TTA step would start. Deterministic: no randomness,
CPU ops only.
"""

from __future__ import annotations

import torch

from ugg.gen.codec import LatentCodec
from ugg.gen.denoiser import Modalities
from ugg.gen.tta import TTALoss, TTAParams


class EnergyGuidance:
    """``(x̂_0, scheduler index) -> guided x̂_0`` for one object's points (N, 3), metres."""

    def __init__(self, codec: LatentCodec, object_points: torch.Tensor, weights: TTAParams, scale: float,
                 first_index: int | None = None):
        self.codec = codec
        self.points = object_points
        self.loss = TTALoss(codec.hand, object_points)
        self.weights = weights
        self.scale = scale
        #: Guide only at scheduler indices at or below this one (None: every step).
        self.first_index = first_index

    def grasp_energy(self, pose: torch.Tensor, placed: torch.Tensor) -> torch.Tensor:
        """E (B,) of poses (B, pose_dim) and anchors (B, N_c, 3) in metres."""
        terms = self.loss.terms(pose, placed, skip=frozenset({"spen"}))
        on_surface = torch.cdist(placed, self.points[None].expand(placed.shape[0], -1, -1)).amin(dim=-1).sum(dim=-1)
        w = self.weights
        return w.pen * terms.pen + w.joint * terms.joint + w.cont * (terms.cont + on_surface)

    def energy(self, hand: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
        """E (B,) of latent hands (B, d_h + 9) and anchors (B, N_c, 3)."""
        return self.grasp_energy(self.codec.decode_hand(hand), self.codec.decode_anchors(anchors))

    def __call__(self, x0: Modalities, index: int) -> Modalities:
        if self.scale == 0 or (self.first_index is not None and index > self.first_index):
            return x0
        hand = x0.hand.detach().requires_grad_(True)
        anchors = x0.anchors.detach().requires_grad_(True)
        hand_grad, anchor_grad = torch.autograd.grad(self.energy(hand, anchors).sum(), [hand, anchors])
        return x0._replace(hand=(hand - self.scale * hand_grad).detach(),
                           anchors=(anchors - self.scale * anchor_grad).detach())


class DiscriminatorGuidance(EnergyGuidance):
    """Classifier guidance: −log p(success) of a physics discriminator, ``disc_weight`` times, plus the TTA
    energy where ``with_energy``. ``normals`` (N, 3) are the object's outward normals at its points."""

    def __init__(self, codec: LatentCodec, object_points: torch.Tensor, normals: torch.Tensor, weights: TTAParams,
                 scale: float, discriminator, disc_weight: float, with_energy: bool, first_index: int | None = None):
        super().__init__(codec, object_points, weights, scale, first_index)
        self.discriminator = discriminator.eval().requires_grad_(False)
        self.normals = normals
        self.disc_weight = disc_weight
        self.with_energy = with_energy
        # The object's grouping depends on its coordinates only: computed once, expanded per batch.
        self.grouping = self.discriminator.group(object_points[None])

    def grasp_energy(self, pose: torch.Tensor, placed: torch.Tensor) -> torch.Tensor:
        batch = pose.shape[0]
        points = self.points[None].expand(batch, -1, -1)
        logits = self.discriminator(points, pose, placed, grouping=self.grouping.expand(batch),
                                    normals=self.normals[None].expand(batch, -1, -1))
        energy = self.disc_weight * torch.nn.functional.softplus(logits[:, 0] - logits[:, 1])
        return energy + super().grasp_energy(pose, placed) if self.with_energy else energy
