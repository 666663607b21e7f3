"""Ranking candidates with a trained discriminator: probabilities, then the top n of m per group (paper B.4)."""

from __future__ import annotations

from collections.abc import Hashable, Sequence

import numpy as np
import torch

from ugg.disc.model import PhysicsDiscriminator
from ugg.errors import BadInput


def score(
    model: PhysicsDiscriminator,
    points: np.ndarray | torch.Tensor,
    hand_poses: np.ndarray | torch.Tensor,
    anchors: np.ndarray | torch.Tensor | None = None,
    anchor_mask: np.ndarray | torch.Tensor | None = None,
    *,
    normals: np.ndarray | torch.Tensor | None = None,
    batch_size: int = 256,
) -> np.ndarray:
    """Success probabilities ``(B,)`` float32 of ``B`` candidates, in batches, without gradients.

    ``points`` is ``(B, N, 3)``, or ``(N, 3)`` for one object shared by every
    candidate (no copy per row is made up front); ``hand_poses`` ``(B, 31)``;
    ``anchors`` ``(B, 5, 3)`` with ``anchor_mask`` ``(B,)`` (default: every row
    that has anchors uses them); ``normals``, the outward normals at ``points``
    (same shape), are passed only to a model whose ``config.needs_normals``
    (and required there). The model is put in eval mode and runs on its
    own device; the result is a numpy array. A row's probability does not
    depend on the batch it is scored in.
    """
    # Copies: the catalogue's clouds arrive as read-only Arrow buffers, which torch warns about (and
    # `label --disc` printed that warning); a cloud is 24 KiB, poses are smaller still.
    hand_poses = torch.as_tensor(np.array(hand_poses, dtype=np.float32))
    points = torch.as_tensor(np.array(points, dtype=np.float32))
    count = hand_poses.shape[0]
    shared_cloud = points.ndim == 2
    if not shared_cloud and points.shape[0] != count:
        raise BadInput(f"{points.shape[0]} point clouds for {count} hand poses")
    if not model.config.needs_normals:
        normals = None
    elif normals is None:
        raise BadInput(f"hand_geometry {model.config.hand_geometry!r} needs the object's normals")
    else:
        normals = torch.as_tensor(np.array(normals, dtype=np.float32))
        if normals.shape != points.shape:
            raise BadInput(f"normals {tuple(normals.shape)} for points {tuple(points.shape)}")
    if anchors is not None:
        anchors = torch.as_tensor(np.array(anchors, dtype=np.float32))
        anchor_mask = (
            torch.ones(count, dtype=torch.bool)
            if anchor_mask is None
            else torch.as_tensor(np.asarray(anchor_mask, dtype=bool))
        )
    model.eval()
    device = next(model.parameters()).device
    points, hand_poses = points.to(device), hand_poses.to(device)
    if normals is not None:
        normals = normals.to(device)
    if anchors is not None:
        anchors, anchor_mask = anchors.to(device), anchor_mask.to(device)
    probabilities = np.empty(count, dtype=np.float32)
    with torch.no_grad():
        # One object for every candidate: its FPS + kNN grouping is computed once.
        shared_grouping = model.group(points.unsqueeze(0)) if shared_cloud else None
        for start in range(0, count, batch_size):
            rows = slice(start, min(start + batch_size, count))
            size = rows.stop - rows.start
            if shared_cloud:
                batch_points, grouping = points.expand(size, *points.shape), shared_grouping.expand(size)
                batch_normals = None if normals is None else normals.expand(size, *normals.shape)
            else:
                batch_points, grouping = points[rows], None
                batch_normals = None if normals is None else normals[rows]
            batch_anchors = None if anchors is None else anchors[rows]
            batch_mask = None if anchors is None else anchor_mask[rows]
            probabilities[rows] = (
                model.success_probability(
                    batch_points, hand_poses[rows], batch_anchors, batch_mask, grouping=grouping, normals=batch_normals
                )
                .cpu()
                .numpy()
            )
    return probabilities


def top_n_per_group(scores: Sequence[float] | np.ndarray, group_keys: Sequence[Hashable], n: int) -> np.ndarray:
    """Indices (ascending) of the ``n`` highest scores in each group, e.g. per ``(object_id, scale)``.

    Ties go to the lower index, so the same scores keep the same rows on any
    machine; a group with at most ``n`` rows is kept whole. NaN scores are refused.
    """
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim != 1 or len(group_keys) != len(scores):
        raise BadInput(f"{len(group_keys)} group keys for {scores.shape} scores")
    if np.isnan(scores).any():
        raise BadInput("scores contain NaN")
    if n < 0:
        raise BadInput(f"n must be >= 0, got {n}")
    codes: dict[Hashable, int] = {}
    group = np.array([codes.setdefault(key, len(codes)) for key in group_keys], dtype=np.int64)
    index = np.arange(len(scores))
    # Last key is primary: group, then score descending, then index ascending.
    order = np.lexsort((index, -scores, group))
    sorted_groups = group[order]
    starts = np.searchsorted(sorted_groups, sorted_groups, side="left")
    rank_in_group = np.arange(len(order)) - starts
    return np.sort(order[rank_in_group < n])
