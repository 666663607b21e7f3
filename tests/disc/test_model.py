"""The discriminator's forward pass: shapes, batch independence, masking, normalisation, checkpoints."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from tests.disc.synthetic import synthetic_rows
from ugg.disc.model import (
    CHECKPOINT_KIND,
    HAND_GEOMETRIES,
    HAND_KEYPOINTS_NEAREST,
    HAND_KEYPOINTS_SIGNED,
    HAND_POSE_TOKENS,
    DiscriminatorConfig,
    PhysicsDiscriminator,
    discriminator_checkpoint_files,
    discriminator_from_checkpoint_files,
    discriminator_loss,
    load_discriminator,
    save_discriminator,
)
from ugg.hand import forward_kinematics
from ugg.hand.geometry import keypoints
from ugg.models.checkpoint import CONFIG_FILE, WEIGHTS_FILE, CheckpointError, checkpoint_files
from ugg.models.grasp_features import keypoint_features
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

TINY = DiscriminatorConfig(width=16, n_centres=8, group_size=8, heads=2)


def _inputs(rows: int = 6, points: int = 64, seed: int = 0):
    data = synthetic_rows(2, rows // 2, points, seed=seed)
    return tuple(torch.from_numpy(data[key]) for key in ("points", "hand_pose", "anchors", "anchor_mask"))


def _normals(rows: int = 6, points: int = 64, seed: int = 0) -> torch.Tensor:
    """The outward normals at ``_inputs``'s points (same arguments)."""
    return torch.from_numpy(synthetic_rows(2, rows // 2, points, seed=seed)["normals"])


def test_two_logits_per_row_and_a_finite_loss():
    model = PhysicsDiscriminator(TINY)
    logits = model(*_inputs(), normals=_normals())
    assert logits.shape == (6, 2)
    loss = discriminator_loss(logits, torch.tensor([0, 1, 0, 1, 1, 0]))
    assert torch.isfinite(loss)
    loss.backward()
    assert all(p.grad is not None for p in model.parameters())


def test_a_row_scores_the_same_alone_or_in_a_batch():
    model = PhysicsDiscriminator(TINY).eval()
    inputs, normals = _inputs(), _normals()
    with torch.no_grad():
        together = model(*inputs, normals=normals)
        alone = torch.cat([model(*(x[i : i + 1] for x in inputs), normals=normals[i : i + 1]) for i in range(6)])
    torch.testing.assert_close(together, alone, rtol=1e-5, atol=1e-6)


def test_anchors_of_rows_without_them_are_ignored_and_used_where_present():
    model = PhysicsDiscriminator(TINY).eval()
    points, pose, anchors, _ = _inputs()
    normals = _normals()  # the default model reads them
    mask = torch.tensor([True, False, True, False, True, False])
    moved = anchors + 0.05
    with torch.no_grad():
        before = model(points, pose, anchors, mask, normals=normals)
        after = model(points, pose, moved, mask, normals=normals)
        none = model(points, pose, None, None, normals=normals)
    torch.testing.assert_close(before[~mask], after[~mask])
    torch.testing.assert_close(before[~mask], none[~mask])
    assert not torch.allclose(before[mask], after[mask])


def test_joints_are_normalised_by_the_mjcf_limits():
    model = PhysicsDiscriminator(TINY)
    assert np.array_equal(model.joint_lower.numpy(), np.asarray(SHADOW.joint_lower, dtype=np.float32))
    assert np.array_equal(model.joint_upper.numpy(), np.asarray(SHADOW.joint_upper, dtype=np.float32))
    # The limits are not weights: they come from ugg.hand, never from a checkpoint.
    assert "joint_lower" not in model.state_dict()


def test_same_init_seed_same_weights_other_seed_other_weights():
    first = PhysicsDiscriminator(TINY).state_dict()
    second = PhysicsDiscriminator(TINY).state_dict()
    other = PhysicsDiscriminator(DiscriminatorConfig(**{**TINY.to_dict(), "init_seed": 1})).state_dict()
    assert all(torch.equal(first[name], second[name]) for name in first)
    assert not all(torch.equal(first[name], other[name]) for name in first)


def test_pose_of_the_wrong_width_is_refused():
    points, pose, _, _ = _inputs()
    with pytest.raises(ValueError, match="hand_pose"):
        PhysicsDiscriminator(TINY)(points, pose[:, :30])


@pytest.mark.parametrize("hand_geometry", HAND_GEOMETRIES)
def test_checkpoint_round_trip_scores_identically(tmp_path, hand_geometry):
    config = DiscriminatorConfig(**{**TINY.to_dict(), "hand_geometry": hand_geometry})
    model = PhysicsDiscriminator(config)
    with torch.no_grad():
        next(model.parameters()).add_(0.5)  # not the freshly initialised weights
    inputs = _inputs()
    if config.needs_normals:
        inputs = (*inputs, None, _normals())
    written = save_discriminator(tmp_path, model, metrics={"roc_auc": 0.8}, extra={"command": "train-disc"})
    loaded, document = load_discriminator(tmp_path)
    assert document == written and document["kind"] == CHECKPOINT_KIND and document["command"] == "train-disc"
    assert DiscriminatorConfig.from_dict(document["config"]["model"]) == config
    assert document["config"]["model"]["hand_geometry"] == hand_geometry
    with torch.no_grad():
        assert model.eval()(*inputs).numpy().tobytes() == loaded(*inputs).numpy().tobytes()
    files = discriminator_checkpoint_files(model, metrics={"roc_auc": 0.8}, extra={"command": "train-disc"})
    from_bytes, _ = discriminator_from_checkpoint_files(files[WEIGHTS_FILE], files[CONFIG_FILE], "mem://d")
    with torch.no_grad():
        assert from_bytes(*inputs).numpy().tobytes() == loaded(*inputs).numpy().tobytes()


def test_weights_that_do_not_fit_the_config_are_refused():
    model = PhysicsDiscriminator(TINY)
    document = {"kind": CHECKPOINT_KIND, "config": {"model": {**TINY.to_dict(), "width": 32}, "train": {}}}
    files = checkpoint_files(model.state_dict(), document)
    with pytest.raises(CheckpointError, match="do not fit") as caught:
        discriminator_from_checkpoint_files(files[WEIGHTS_FILE], files[CONFIG_FILE], "mem://d")
    assert "\n" not in str(caught.value)
    bad = json.loads(files[CONFIG_FILE])
    bad["config"]["model"]["colour"] = "red"
    with pytest.raises(CheckpointError, match="unknown discriminator config key"):
        discriminator_from_checkpoint_files(files[WEIGHTS_FILE], json.dumps(bad).encode(), "mem://d")


def test_new_models_see_the_hand_keypoints_and_their_nearest_object_points():
    assert DiscriminatorConfig().hand_geometry == HAND_KEYPOINTS_SIGNED
    assert DiscriminatorConfig.with_overrides({}) == DiscriminatorConfig()
    with pytest.raises(ValueError, match="hand_geometry"):
        DiscriminatorConfig(hand_geometry="mesh")


def test_a_stored_config_without_hand_geometry_is_the_pose_model_and_scores_as_written():
    """Checkpoints written before ``hand_geometry`` existed (the key absent) load as the pose-token model."""
    old = {key: value for key, value in TINY.to_dict().items() if key != "hand_geometry"}
    config = DiscriminatorConfig.from_dict(old)
    assert config.hand_geometry == HAND_POSE_TOKENS
    model = PhysicsDiscriminator(config)
    with torch.no_grad():
        next(model.parameters()).add_(0.5)
    # A pose model has only the weights the old code had: none of the keypoint layers.
    assert not any(name.startswith("keypoint") for name in model.state_dict())
    files = checkpoint_files(model.state_dict(), {"kind": CHECKPOINT_KIND, "config": {"model": old, "train": {}}})
    loaded, document = discriminator_from_checkpoint_files(files[WEIGHTS_FILE], files[CONFIG_FILE], "mem://old")
    assert "hand_geometry" not in document["config"]["model"] and loaded.config.hand_geometry == HAND_POSE_TOKENS
    inputs = _inputs()
    with torch.no_grad():
        assert model.eval()(*inputs).numpy().tobytes() == loaded(*inputs).numpy().tobytes()


def test_the_keypoint_layers_are_drawn_after_every_other_weight():
    """So a pose model of an init seed starts from the very weights the code before hand_geometry drew."""
    pose = PhysicsDiscriminator(DiscriminatorConfig(**{**TINY.to_dict(), "hand_geometry": HAND_POSE_TOKENS}))
    keypoint = PhysicsDiscriminator(TINY).state_dict()
    shared = pose.state_dict()
    assert set(shared) < set(keypoint)
    assert all(torch.equal(shared[name], keypoint[name]) for name in shared)


def test_keypoint_features_place_the_hand_points_by_forward_kinematics_and_find_the_nearest_object_point():
    from scipy.spatial import cKDTree

    points, pose, _, _ = _inputs(rows=4, points=256, seed=3)
    features = keypoint_features(points, pose, hand=SHADOW, nearest=True, position_scale_m=0.3, local_scale_m=0.02)
    assert features.shape == (4, len(keypoints(SHADOW).link), 10)
    frames = forward_kinematics(SHADOW, pose.double())
    local = torch.tensor(keypoints(SHADOW).points)
    link = torch.tensor(keypoints(SHADOW).link)
    expected = (frames.rotation[:, link] @ local[..., None]).squeeze(-1) + frames.translation[:, link]
    torch.testing.assert_close(features[..., :3].double() * 0.3, expected, rtol=0, atol=1e-6)
    # Palmar directions: unit vectors, rotated with their links.
    assert torch.allclose(features[..., 3:6].norm(dim=-1), torch.ones(4, features.shape[1]), atol=1e-6)
    for row in range(4):
        distance, index = cKDTree(points[row].numpy()).query(expected[row].numpy())
        offsets = points[row].numpy()[index] - expected[row].numpy()
        np.testing.assert_allclose(features[row, :, 6:9].numpy() * 0.02, offsets, atol=1e-6)
        np.testing.assert_allclose(features[row, :, 9].numpy() * 0.02, distance, atol=1e-6)
    assert keypoint_features(points, pose, hand=SHADOW, nearest=False).shape == (4, len(keypoints(SHADOW).link), 6)



def test_the_signed_distance_is_the_keypoint_height_along_the_nearest_points_normal():
    from scipy.spatial import cKDTree

    points, pose, _, _ = _inputs(rows=4, points=256, seed=3)
    normals = _normals(rows=4, points=256, seed=3)
    nearest = keypoint_features(points, pose, hand=SHADOW, nearest=True, local_scale_m=0.02)
    features = keypoint_features(points, pose, hand=SHADOW, nearest=True, normals=normals, local_scale_m=0.02)
    assert features.shape == (4, len(keypoints(SHADOW).link), 11)
    # The first ten features are the nearest variant's, unchanged.
    assert features[..., :10].numpy().tobytes() == nearest.numpy().tobytes()
    positions = features[..., :3].double().numpy() * 0.3
    heights = []
    for row in range(4):
        _, index = cKDTree(points[row].numpy()).query(positions[row])
        height = ((positions[row] - points[row].numpy()[index]) * normals[row].numpy()[index]).sum(axis=-1)
        np.testing.assert_allclose(features[row, :, 10].numpy() * 0.02, height, atol=1e-6)
        heights.append(height)
    # The synthetic objects are convex ellipsoids: a keypoint outside (farther from the centre than its
    # nearest surface point, along the normal) has a positive height, one inside a negative one.
    heights = np.concatenate(heights)
    assert (heights > 0).any() and (heights < 0).any()
    flipped = keypoint_features(points, pose, hand=SHADOW, nearest=True, normals=-normals, local_scale_m=0.02)
    torch.testing.assert_close(flipped[..., 10], -features[..., 10])
    with pytest.raises(ValueError, match="nearest"):
        keypoint_features(points, pose, hand=SHADOW, nearest=False, normals=normals)


def test_the_signed_model_needs_normals_and_the_others_ignore_them():
    points, pose, anchors, mask = _inputs()
    normals = _normals()
    signed = PhysicsDiscriminator(DiscriminatorConfig(**{**TINY.to_dict(), "hand_geometry": HAND_KEYPOINTS_SIGNED}))
    assert signed.config.needs_normals
    with pytest.raises(ValueError, match="needs normals"):
        signed(points, pose, anchors, mask)
    with pytest.raises(ValueError, match="needs normals"):
        signed(points, pose, anchors, mask, normals=normals[:, :10])
    with torch.no_grad():
        inside_out = signed(points, pose, anchors, mask, normals=-normals)
        assert not torch.equal(signed(points, pose, anchors, mask, normals=normals), inside_out)
    for hand_geometry in (HAND_POSE_TOKENS, HAND_KEYPOINTS_NEAREST):
        model = PhysicsDiscriminator(DiscriminatorConfig(**{**TINY.to_dict(), "hand_geometry": hand_geometry})).eval()
        assert not model.config.needs_normals
        with torch.no_grad():
            plain = model(points, pose, anchors, mask).numpy().tobytes()
            assert model(points, pose, anchors, mask, normals=normals).numpy().tobytes() == plain
