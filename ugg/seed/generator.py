"""``seed-v2``: DexGraspNet-style grasp synthesis, the round-0 generator.

For each batch of ``batch_size`` candidates: palms placed around the inflated
convex hull (``initialization``), DexGraspNet's energy (``energy``) minimised
by Adam with restarts (``optimizer``), ``iterations`` gradient steps in all,
then contact anchors drawn on the object near the final hand (``anchors``).

Determinism: batch ``k`` of ``sample(obj, n, seed)`` draws everything from
streams seeded by ``(seed, k)`` (numpy ``SeedSequence``; a ``torch.Generator``),
never from global RNG state, and uses only ops that are deterministic on a CPU,
so the same object, ``n``, ``seed`` and params give bitwise identical poses.
The first batches of a larger ``n`` equal the batches of a smaller one. The
torch thread count is a resource, not a param: the tests check that one and two
threads give the same bytes.

Versions: ``seed-v2`` minimises the same energy as ``seed-v1`` (equal to 1e-5
on random poses, ``tests/seed/test_energy.py``) about four times faster: the
penetration terms measure only the points that can be inside a primitive and
the contact distance finds the nearest object sample with a k-d tree. The
floating-point sums run in another order, and the optimisation amplifies that
rounding, so the poses are not seed-v1's bytes: hence the new id. seed-v1 is
commit 2eb80fb's ``ugg/seed``.
"""

from __future__ import annotations

import numpy as np
import torch

from ugg.conventions import N_CONTACTS, POSE_DIM, POSE_ROT6D
from ugg.generators.base import Candidates, Generator
from ugg.hand.geometry import contact_candidates
from ugg.hand.rotations import matrix_to_rot6d, rot6d_to_matrix
from ugg.objects.instance import ObjectInstance
from ugg.seed.anchors import contact_anchors
from ugg.seed.energy import SeedEnergy
from ugg.seed.initialization import initial_poses
from ugg.seed.object_surface import ObjectSurface
from ugg.seed.optimizer import adam_with_restarts
from ugg.seed.params import SeedParams
from ugg.torch_threads import torch_threads


class SeedGenerator(Generator):
    """Grasps found by minimising DexGraspNet's energy from randomised starts.

    ``num_threads`` torch threads run the optimisation (set for the call and
    restored after): one by default, as a trial worker is given one CPU.
    """

    id = "seed-v2"

    def __init__(self, params: SeedParams | None = None, *, num_threads: int = 1):
        if num_threads < 1:
            raise ValueError(f"num_threads must be at least 1, got {num_threads}")
        self.params = SeedParams() if params is None else params
        self.num_threads = num_threads

    def sample(self, obj: ObjectInstance, n: int, seed: int) -> Candidates:
        """``n`` optimised grasps of ``obj`` with their contact anchors (see the module docstring)."""
        if n < 0 or seed < 0:
            raise ValueError(f"n and seed must be non-negative, got n={n}, seed={seed}")
        params = self.params
        poses, anchors = [np.zeros((0, POSE_DIM), np.float32)], [np.zeros((0, N_CONTACTS, 3), np.float32)]
        with torch_threads(self.num_threads):
            points = torch.tensor(obj.points, dtype=torch.float32)  # a copy: catalogue arrays are read-only
            energy = SeedEnergy(ObjectSurface.of(obj), points, contact_candidates(per_link=params.candidates_per_link))
            for batch, start in enumerate(range(0, n, params.batch_size)):
                count = min(params.batch_size, n - start)
                init_stream, torch_stream, anchor_stream = np.random.SeedSequence([seed, batch]).spawn(3)
                init_rng = np.random.default_rng(init_stream)
                generator = torch.Generator().manual_seed(int(torch_stream.generate_state(1, np.uint64)[0]))
                pose = _orthonormal_rot6d(self._optimise(obj, energy, count, init_rng, generator))
                poses.append(pose.numpy())
                anchors.append(contact_anchors(pose, points, params.anchor_eta_m, np.random.default_rng(anchor_stream)))
        return Candidates(hand_poses=np.concatenate(poses), contact_anchors=np.concatenate(anchors))

    def _optimise(
        self, obj: ObjectInstance, energy: SeedEnergy, count: int, init_rng: np.random.Generator, generator: torch.Generator
    ) -> torch.Tensor:
        """Optimised poses (count, 31) of one batch."""
        params = self.params

        def start() -> tuple[torch.Tensor, torch.Tensor]:
            pose = initial_poses(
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
