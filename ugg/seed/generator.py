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

import contextlib
import math
from dataclasses import dataclass, field

import numpy as np
import torch

from ugg.conventions import N_CONTACTS, POSE_DIM, POSE_ROT6D
from ugg.generators.base import Candidates, Generator
from ugg.hand.geometry import contact_candidates
from ugg.hand.rotations import matrix_to_rot6d, rot6d_to_matrix
from ugg.objects.instance import ObjectInstance
from ugg.seed.anchors import contact_anchors
from ugg.seed.energy import EnergyWeights, SeedEnergy
from ugg.seed.initialization import initial_poses
from ugg.seed.object_surface import ObjectSurface
from ugg.seed.optimizer import AdamRestarts, adam_with_restarts


@dataclass(frozen=True)
class SeedParams:
    """Everything that determines ``seed-v2``'s output (recorded as ``generator_params``).

    Lengths in metres, angles in radians. ``iterations`` gradient steps per
    hand, split over ``optimizer.restarts``; ``n_contacts`` contact candidates
    per hand enter the force-closure and distance terms; ``candidates_per_link``
    is the density of the hand's candidate set; ``anchor_eta_m`` is η of the
    contact anchors (DESIGN §3). ``batch_size`` hands are optimised together, and each batch
    draws from its own seeded streams, so it is part of the result too.

    Defaults, measured in SAPIEN trials (benchmarks/README.md): 600 steps and
    6 contacts (with the annealing, 600 steps gave 57 % success against 45 % at
    300 and 65 % at 1000, for 1.7 times the cost; 6 contacts 64 % against 57 %
    with DexGraspNet's 4, 8 no better and deeper), two Adam restarts (68 % success,
    41 % all six; three 69 % and 39 %, four 67 % and 35 %); a start nearer than
    DexGraspNet's (hull inflated 0.1 m, palm 0 to 5 cm behind it, against its
    0.2 m and 20 to 30 cm: 64 % against 36 % in 600 annealing steps).
    """

    iterations: int = 600
    batch_size: int = 32
    n_contacts: int = 6
    weights: EnergyWeights = field(default_factory=EnergyWeights)
    optimizer: AdamRestarts = field(default_factory=AdamRestarts)
    hull_inflation_m: float = 0.1
    distance_range_m: tuple[float, float] = (0.0, 0.05)
    tilt_range_rad: tuple[float, float] = (-math.pi / 6, math.pi / 6)
    joint_jitter: float = 0.1
    candidates_per_link: int = 10
    anchor_eta_m: float = 0.005

    def __post_init__(self) -> None:
        if self.iterations < 0 or self.batch_size < 1 or self.n_contacts < 1:
            raise ValueError(f"invalid seed params: {self}")


@contextlib.contextmanager
def _torch_threads(count: int):
    previous = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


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
        with _torch_threads(self.num_threads):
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
