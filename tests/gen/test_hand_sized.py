"""The UGG generator sized per hand: a LEAP Hand generator trains, records its hand, samples LEAP grasps
(16 joints, within the LEAP limits, adapted by TTA on the LEAP geometry) and is refused for another hand."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from tests.gen.fixtures import repeating_batches, train_joints_generator
from tests.seed.objects import box_object
from ugg.gen.config import preset
from ugg.gen.training import TrainConfig, train_hand_vae, warm_start_tensors
from ugg.hand.registry import get_hand
from ugg.models.checkpoint import CheckpointError
from ugg.seed.anchors import contact_anchors
from ugg.seed.initialization import initial_poses

LEAP = get_hand("leap")
FAST = dict(learning_rate=1e-3, min_learning_rate=1e-5, log_every=5, checkpoint_every=10, hand="leap")


@pytest.fixture(scope="module")
def leap_data():
    obj = box_object(0.08)
    obj = dataclasses.replace(obj, points=obj.points[:256].copy(), normals=obj.normals[:256].copy())
    rng = np.random.default_rng(0)
    poses = initial_poses(LEAP, obj, 8, rng, hull_inflation_m=0.02, distance_range_m=(0.0, 0.01),
                          tilt_range_rad=(-0.5, 0.5), joint_jitter=0.3).astype(np.float32)
    anchors = contact_anchors(LEAP, torch.as_tensor(poses), torch.as_tensor(obj.points), 0.005, rng)
    return obj, poses, anchors


@pytest.fixture(scope="module")
def leap_generator(leap_data, tmp_path_factory):
    return train_joints_generator(*leap_data, tmp_path_factory.mktemp("leap-gen"), object_steps=5, diffusion_steps=10,
                                  preset="tiny-v2", **FAST)


def test_presets_are_sized_by_the_hand_and_the_shadowhand_presets_are_unchanged():
    assert preset("tiny") is preset("tiny", "shadow") and preset("tiny").hand_vae.joints == 22
    vae, joints = preset("tiny", "leap"), preset("tiny-v2", "leap")
    assert vae.hand == "leap" and vae.hand_vae.joints == 16 and vae.denoiser.hand_latent == vae.hand_vae.latent
    assert joints.denoiser.hand_latent == 16 and joints.denoiser.hand_dim == 16 + 9
    with pytest.raises(ValueError, match="hand VAE takes 22 joints, hand 'leap' has 16"):
        dataclasses.replace(preset("tiny"), hand="leap")


def test_a_leap_hand_vae_trains_on_leap_joints(leap_data, tmp_path):
    obj, poses, anchors = leap_data
    metrics = train_hand_vae(TrainConfig(preset="tiny", **FAST, steps=4), repeating_batches(obj, poses, anchors, 4),
                             tmp_path / "hand")
    document = json.loads((tmp_path / "hand" / "config.json").read_text())
    assert document["config"]["joints"] == 16 and np.isfinite(metrics["loss"])


def test_a_leap_generator_records_its_hand_and_samples_leap_grasps_within_its_limits(leap_generator, leap_data):
    from ugg.gen.generator import UGGGenerator

    obj, _, _ = leap_data
    document = json.loads((leap_generator / "config.json").read_text())
    assert document["config"]["hand"] == LEAP.identity
    generator = UGGGenerator(leap_generator, tta_steps=3, tta_restarts=1, batch_size=4)
    assert generator.hand_id == "leap" and generator.model.denoiser.keypoint_identity.shape[0] == 1 + 71 + 4
    candidates = generator.sample(obj, 5, seed=0)
    assert candidates.hand_poses.shape == (5, LEAP.pose_dim) and np.isfinite(candidates.hand_poses).all()
    joints = candidates.hand_poses[:, 9:]
    assert (joints >= LEAP.joint_lower - 1e-6).all() and (joints <= LEAP.joint_upper + 1e-6).all()
    again = UGGGenerator(leap_generator, tta_steps=3, tta_restarts=1, batch_size=4).sample(obj, 5, seed=0)
    assert np.array_equal(candidates.hand_poses, again.hand_poses)


def test_a_leap_generator_is_refused_for_the_shadowhand_and_as_a_shadowhand_warm_start(leap_generator):
    from ugg.generators import make_generator
    from ugg.models.checkpoint import load_checkpoint

    with pytest.raises(ValueError, match="is for hand 'leap', not 'shadow'"):
        make_generator(f"ugg:{leap_generator}", "shadow")
    assert make_generator(f"ugg:{leap_generator},tta_steps=0", "leap").hand_id == "leap"
    _, document = load_checkpoint(leap_generator, "ugg-generator")
    shadow_run = TrainConfig(preset="tiny-v2", init_from_sha256=document["weights_sha256"])
    with pytest.raises(CheckpointError, match="warm start is for hand 'leap', this run trains hand 'shadow'"):
        warm_start_tensors(leap_generator, "denoiser.", shadow_run)


def test_a_generator_config_whose_hand_digest_differs_is_refused_naming_both():
    from ugg.gen.config import GeneratorConfig

    data = preset("tiny-v2", "leap").to_dict()
    assert GeneratorConfig.from_dict(data) == preset("tiny-v2", "leap")
    data["hand"] = {"id": "leap", "digest": "0" * 16}
    with pytest.raises(ValueError, match=f"digest {'0' * 16}, this one has {LEAP.digest[:16]}"):
        GeneratorConfig.from_dict(data)
