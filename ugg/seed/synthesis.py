"""The seed generator's work: one batch after another of hands optimised on an object.

Kept apart from :class:`ugg.seed.generator.SeedGenerator` so that describing
the generator (its id, params and resources, which every driver does before a
round) imports neither torch nor the energy: that cost a driver 1.9 s.
"""

from __future__ import annotations

import numpy as np
import torch

from ugg.conventions import N_CONTACTS, POSE_ROT6D
from ugg.hand.geometry import contact_candidates
from ugg.hand.registry import Hand
from ugg.hand.rotations import matrix_to_rot6d, rot6d_to_matrix
from ugg.objects.instance import ObjectInstance
from ugg.seed.anchors import contact_anchors
from ugg.seed.energy import SeedEnergy
from ugg.seed.initialization import initial_poses
from ugg.seed.object_surface import ObjectSurface
from ugg.seed.optimizer import adam_with_restarts
from ugg.seed.params import SeedParams


def synthesise(
    hand: Hand, obj: ObjectInstance, n: int, seed: int, params: SeedParams
) -> tuple[np.ndarray, np.ndarray]:
    """Poses (n, hand.pose_dim) and contact anchors (n, N_c, 3) of ``n`` optimised grasps of ``obj``;
    batch ``k`` draws from streams seeded by ``(seed, k)`` (see :mod:`ugg.seed.generator`)."""
    poses, anchors = [np.zeros((0, hand.pose_dim), np.float32)], [np.zeros((0, N_CONTACTS, 3), np.float32)]
    points = torch.tensor(obj.points, dtype=torch.float32)  # a copy: catalogue arrays are read-only
    energy = SeedEnergy(
        hand, ObjectSurface.of(obj), points, contact_candidates(hand, per_link=params.candidates_per_link)
    )
    for batch, start in enumerate(range(0, n, params.batch_size)):
        count = min(params.batch_size, n - start)
        init_stream, torch_stream, anchor_stream = np.random.SeedSequence([seed, batch]).spawn(3)
        init_rng = np.random.default_rng(init_stream)
        generator = torch.Generator().manual_seed(int(torch_stream.generate_state(1, np.uint64)[0]))
        pose = _orthonormal_rot6d(_optimise(obj, energy, count, init_rng, generator, params))
        poses.append(pose.numpy())
        anchors.append(contact_anchors(hand, pose, points, params.anchor_eta_m, np.random.default_rng(anchor_stream)))
    return np.concatenate(poses), np.concatenate(anchors)


def _optimise(
    obj: ObjectInstance, energy: SeedEnergy, count: int, init_rng: np.random.Generator, generator: torch.Generator,
    params: SeedParams,
) -> torch.Tensor:
    """Optimised poses (count, D) of one batch."""
    def start() -> tuple[torch.Tensor, torch.Tensor]:
        pose = initial_poses(
            energy.hand,
            obj,
            count,
            init_rng,
            hull_inflation_m=params.hull_inflation_m,
            distance_range_m=params.distance_range_m,
            tilt_range_rad=params.tilt_range_rad,
            joint_jitter=params.joint_jitter,
        )
        contact_index = torch.randint(energy.n_candidates, (count, params.n_contacts), generator=generator)
        return torch.as_tensor(pose, dtype=torch.float32), contact_index

    return adam_with_restarts(
        lambda pose, index: energy.terms(pose, index).total(params.weights), start, params.iterations, params.optimizer
    )


def _orthonormal_rot6d(pose: torch.Tensor) -> torch.Tensor:
    """The same hand placement with rot6d replaced by the two columns of the rotation it
    stands for: the optimiser moves rot6d freely, consumers expect orthonormal columns."""
    pose = pose.detach().clone()
    pose[:, POSE_ROT6D] = matrix_to_rot6d(rot6d_to_matrix(pose[:, POSE_ROT6D]))
    return pose
