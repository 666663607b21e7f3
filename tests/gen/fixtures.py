"""Small real training data for the generator tests: one box and hands placed around it."""

from __future__ import annotations

import numpy as np
import torch

from tests.seed.objects import box_object
from ugg.seed.anchors import contact_anchors
from ugg.seed.initialization import initial_poses
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")


def box_with_grasps(count: int = 8, seed: int = 0):
    """(object, poses (count, 31) float32, anchors (count, 5, 3) float32): palms around the
    box as the seed optimiser starts them (distinct placements, joints jittered), with their
    contact anchors (the object points nearest each hand)."""
    obj = box_object(0.08)
    rng = np.random.default_rng(seed)
    poses = initial_poses(SHADOW, 
        obj, count, rng, hull_inflation_m=0.02, distance_range_m=(0.0, 0.01), tilt_range_rad=(-0.5, 0.5), joint_jitter=0.3
    ).astype(np.float32)
    anchors = contact_anchors(SHADOW, torch.as_tensor(poses), torch.as_tensor(obj.points), 0.005, rng)
    return obj, poses, anchors


def repeating_batches(obj, poses, anchors, batch_size: int):
    """A ``BatchSource`` cycling through the grasps: batch k holds grasps (k·B + i) mod count."""

    def source(first_step: int):
        step = first_step
        while True:
            index = (step * batch_size + np.arange(batch_size)) % len(poses)
            yield {
                "points": np.broadcast_to(obj.points, (batch_size, *obj.points.shape)).astype(np.float32),
                "hand_pose": poses[index],
                "anchors": anchors[index],
            }
            step += 1

    return source


def train_joints_generator(obj, poses, anchors, root, *, object_steps: int, diffusion_steps: int, **config):
    """A generator of a preset without hand VAE trained on the grasps (batches of 4): the object VAE
    for ``object_steps``, then the diffusion for ``diffusion_steps`` with half its steps at grasp mode's
    condition; ``config`` are the ``TrainConfig`` fields (the preset, the hand, rates). Returns its folder."""
    from ugg.gen.training import TrainConfig, train_diffusion, train_object_vae

    batches = repeating_batches(obj, poses, anchors, 4)
    train_object_vae(TrainConfig(**config, steps=object_steps), batches, root / "object")
    train_diffusion(TrainConfig(**config, steps=diffusion_steps, grasp_fraction=0.5), batches, root / "gen",
                    hand_vae_dir=None, object_vae_dir=root / "object")
    return root / "gen"


def touching_grasps(count: int = 8, seed: int = 0):
    """(object points (N, 3), poses (count, 31), anchors (count, 5, 3)) as torch float32: the
    ``box_with_grasps`` palms each backed out along their placement direction until no object
    point is inside the hand (within 0.5 mm), with anchors drawn within 5 mm of that hand."""
    from ugg.conventions import POSE_TRANSLATION
    from ugg.hand.distance import max_penetration

    obj, poses, _ = box_with_grasps(count, seed)
    points = torch.as_tensor(obj.points)
    pose = torch.as_tensor(poses).clone()
    outward = pose[:, POSE_TRANSLATION] / pose[:, POSE_TRANSLATION].norm(dim=-1, keepdim=True)
    low, high = torch.zeros(count), torch.full((count,), 0.1)
    with torch.no_grad():
        for _ in range(14):  # bisection on the outward shift: 0.1 m / 2^14 < 0.01 mm
            middle = (low + high) / 2
            shifted = pose.clone()
            shifted[:, POSE_TRANSLATION] += middle[:, None] * outward
            inside = max_penetration(SHADOW, shifted, points) > 0.0005
            low, high = torch.where(inside, middle, low), torch.where(inside, high, middle)
    pose[:, POSE_TRANSLATION] += high[:, None] * outward
    anchors = contact_anchors(SHADOW, pose, points, 0.005, np.random.default_rng(seed))
    return points, pose, torch.as_tensor(anchors)
