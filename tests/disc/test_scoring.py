"""Scoring in batches and keeping the top n per group, ties broken by index."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.disc.synthetic import synthetic_rows
from ugg.disc.model import HAND_KEYPOINTS_NEAREST, DiscriminatorConfig, PhysicsDiscriminator
from ugg.disc.scoring import score, top_n_per_group

TINY = DiscriminatorConfig(width=16, n_centres=8, group_size=8, heads=2)


def test_top_n_per_group_by_hand():
    scores = [0.1, 0.9, 0.5, 0.5, 0.2, 0.7, 0.3]
    groups = ["a", "a", "b", "b", "a", "b", "c"]
    assert top_n_per_group(scores, groups, 1).tolist() == [1, 5, 6]
    assert top_n_per_group(scores, groups, 2).tolist() == [1, 2, 4, 5, 6]  # 2 beats its tie 3
    assert top_n_per_group(scores, groups, 3).tolist() == [0, 1, 2, 3, 4, 5, 6]
    assert top_n_per_group(scores, groups, 0).tolist() == []


def test_top_n_accepts_tuple_keys_and_refuses_nan():
    keys = [("obj", 0.06), ("obj", 0.08), ("obj", 0.06)]
    assert top_n_per_group([0.2, 0.1, 0.3], keys, 1).tolist() == [1, 2]
    with pytest.raises(ValueError, match="NaN"):
        top_n_per_group([0.2, float("nan"), 0.3], keys, 1)
    with pytest.raises(ValueError, match="group keys"):
        top_n_per_group([0.2], keys, 1)


def test_top_n_keeps_the_same_rows_whatever_the_row_order_of_other_groups():
    rng = np.random.default_rng(0)
    scores = rng.integers(0, 4, 40).astype(float)  # many ties
    groups = rng.integers(0, 5, 40)
    kept = set(top_n_per_group(scores, list(groups), 3).tolist())
    for group in range(5):
        rows = np.flatnonzero(groups == group)
        ranked = sorted(rows, key=lambda row: (-scores[row], row))[:3]
        assert {row for row in kept if groups[row] == group} == set(ranked)


def test_score_is_batch_size_independent_and_matches_the_model():
    model = PhysicsDiscriminator(TINY)
    data = synthetic_rows(2, 5, 64, seed=0)
    inputs = (data["points"], data["hand_pose"], data["anchors"], data["anchor_mask"])
    normals = data["normals"]  # the default model reads them
    whole = score(model, *inputs, normals=normals, batch_size=256)
    pieces = score(model, *inputs, normals=normals, batch_size=3)
    np.testing.assert_allclose(whole, pieces, rtol=1e-5, atol=1e-6)
    assert whole.dtype == np.float32 and ((whole >= 0) & (whole <= 1)).all()
    with torch.no_grad():
        expected = model.success_probability(*(torch.from_numpy(x) for x in inputs), normals=torch.from_numpy(normals)).numpy()
    np.testing.assert_allclose(whole, expected, rtol=1e-5, atol=1e-6)
    assert not model.training


def test_score_with_one_shared_cloud_equals_the_cloud_per_row():
    model = PhysicsDiscriminator(DiscriminatorConfig(**{**TINY.to_dict(), "hand_geometry": HAND_KEYPOINTS_NEAREST}))
    data = synthetic_rows(1, 7, 64, seed=1)
    per_row = score(model, data["points"], data["hand_pose"], data["anchors"], data["anchor_mask"], batch_size=4)
    shared = score(model, data["points"][0], data["hand_pose"], data["anchors"], data["anchor_mask"], batch_size=4)
    assert per_row.tobytes() == shared.tobytes()
    without_anchors = score(model, data["points"][0], data["hand_pose"])
    assert without_anchors.shape == (7,)


def test_a_signed_model_scores_with_normals_shared_or_per_row_and_refuses_none():
    from ugg.disc.model import HAND_KEYPOINTS_SIGNED

    model = PhysicsDiscriminator(DiscriminatorConfig(**{**TINY.to_dict(), "hand_geometry": HAND_KEYPOINTS_SIGNED}))
    data = synthetic_rows(1, 7, 64, seed=1)
    inputs = (data["hand_pose"], data["anchors"], data["anchor_mask"])
    per_row = score(model, data["points"], *inputs, normals=data["normals"], batch_size=4)
    shared = score(model, data["points"][0], *inputs, normals=data["normals"][0], batch_size=4)
    assert per_row.tobytes() == shared.tobytes()
    with torch.no_grad():
        expected = model.success_probability(
            *(torch.from_numpy(data[key]) for key in ("points", "hand_pose", "anchors", "anchor_mask")),
            normals=torch.from_numpy(data["normals"]),
        ).numpy()
    np.testing.assert_allclose(per_row, expected, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="needs the object's normals"):
        score(model, data["points"], *inputs)
    with pytest.raises(ValueError, match="normals"):
        score(model, data["points"][0], *inputs, normals=data["normals"])
