"""Contact anchors of a grasp (DESIGN §3, paper eq. 2): object points the hand touches."""

from __future__ import annotations

import numpy as np
import torch

from ugg.conventions import N_CONTACTS
from ugg.hand.distance import anchor_distance


def contact_anchors(hand, pose: torch.Tensor, points: torch.Tensor, eta_m: float, rng: np.random.Generator) -> np.ndarray:
    """``N_CONTACTS`` anchors per hand: (B, N_CONTACTS, 3) float32, object frame, metres.

    For each hand (B, hand.pose_dim) of ``hand`` (a ``ugg.hand.registry.Hand``), the anchors are drawn uniformly without replacement
    from the object points (N, 3) within ``eta_m`` of the hand's surface
    (outside or inside it). Where fewer than ``N_CONTACTS`` points are that
    close, the anchors are the ``N_CONTACTS`` points nearest to the surface
    instead, nearest first, so every grasp gets anchors (a grasp that touches
    the object nowhere gets its nearest points).
    """
    with torch.no_grad():
        gap = anchor_distance(hand, pose, points.expand(pose.shape[0], -1, -1)).cpu().numpy()
    cloud = points.cpu().numpy()
    anchors = np.empty((pose.shape[0], N_CONTACTS, 3), dtype=np.float32)
    for hand, distances in enumerate(gap):
        within = np.flatnonzero(distances <= eta_m)
        if len(within) >= N_CONTACTS:
            chosen = rng.choice(within, size=N_CONTACTS, replace=False)
        else:
            chosen = np.argsort(distances, kind="stable")[:N_CONTACTS]
        anchors[hand] = cloud[chosen]
    return anchors
