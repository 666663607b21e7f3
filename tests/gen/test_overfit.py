"""Learnability: trained on one object with 8 grasps, grasp-mode samples land on the training grasps.

The pose distance is the Euclidean distance of the model's normalised pose
(joints in [-1, 1] by their limits, rot6d, translation / 0.3 m). The rule the
model must learn is the training set itself: samples must sit much nearer to
some training grasp than training grasps sit to each other, and cover more
than one of them (a collapsed model that always returns one grasp fails).
"""

import dataclasses

import pytest
import torch

from tests.gen.fixtures import box_with_grasps, repeating_batches
from ugg.gen.generator import UGGGenerator
from ugg.gen.normalization import normalize_pose
from ugg.gen.training import TrainConfig, train_diffusion, train_hand_vae, train_object_vae
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")


def _pose_vectors(poses) -> torch.Tensor:
    joints, rot6d, translation = normalize_pose(SHADOW, torch.as_tensor(poses))
    return torch.cat([joints, rot6d, translation], dim=-1)


@pytest.fixture(scope="module", params=["tiny", "tiny-v2"])
def overfit(request, tmp_path_factory):
    """Both designs: the paper's (hand VAE, pooled scales) and issue 29's grasp-first one (joints,
    per-dimension statistics, keypoint tokens, zero terminal SNR, half the steps at grasp mode's condition)."""
    obj, poses, anchors = box_with_grasps(8)
    obj = dataclasses.replace(obj, points=obj.points[:256].copy(), normals=obj.normals[:256].copy())
    batches = repeating_batches(obj, poses, anchors, 16)
    root = tmp_path_factory.mktemp("overfit")
    grasp_first = request.param == "tiny-v2"
    common = dict(preset=request.param, min_learning_rate=1e-4, checkpoint_every=10_000, log_every=50)
    # The tiny model's ops are too small to gain from threads; on a shared 2-core machine two
    # threads ran about 1 diffusion step a second here, one thread about 25.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        if not grasp_first:
            train_hand_vae(TrainConfig(**common, steps=300, learning_rate=1e-2), batches, root / "hand")
        train_object_vae(TrainConfig(**common, steps=50, learning_rate=3e-3), batches, root / "object")
        train_diffusion(
            TrainConfig(**common, steps=800, learning_rate=3e-3, clean_probability=0.5,
                        grasp_fraction=0.5 if grasp_first else 0.0),
            batches,
            root / "gen",
            hand_vae_dir=None if grasp_first else root / "hand",
            object_vae_dir=root / "object",
        )
    finally:
        torch.set_num_threads(threads)
    return obj, poses, root / "gen"


@pytest.mark.slow
@pytest.mark.parametrize("sampler", ["ddpm", "ddim"])
def test_grasp_mode_samples_land_on_the_training_grasps(overfit, sampler):
    obj, poses, checkpoint = overfit
    training = _pose_vectors(poses)
    between = torch.cdist(training, training).fill_diagonal_(float("inf")).min()
    generator = UGGGenerator(checkpoint, sampler=sampler, tta_steps=0, batch_size=32)
    nearest = torch.cdist(_pose_vectors(generator.sample(obj, 32, seed=0).hand_poses), training).min(dim=1)
    assert nearest.values.median() < 0.25 * between, (nearest.values, between)
    assert len(set(nearest.indices.tolist())) >= 4
