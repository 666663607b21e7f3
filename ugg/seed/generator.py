"""``seed-v3``: DexGraspNet-style grasp synthesis, the round-0 generator.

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
commit 2eb80fb's ``ugg/seed``. ``seed-v3`` runs ``seed-v2``'s restarts side by
side as one batch instead of one after the other (``optimizer.adam_with_restarts``):
the same descent of the same energy, at about half the per-step fixed cost, but
the object points found inside the hands are padded to the widest hand of the
larger batch, so the penetration gradient's sums (and so the poses) round
differently from ``seed-v2``'s. seed-v2 is commit e991b39's ``ugg/seed``.
"""

from __future__ import annotations

from ugg.errors import BadInput
from ugg.generators.base import Candidates, Generator
from ugg.objects.instance import ObjectInstance
from ugg.seed.params import SeedParams


class SeedGenerator(Generator):
    """Grasps found by minimising DexGraspNet's energy from randomised starts.

    ``num_threads`` torch threads run the optimisation (set for the call and
    restored after): one by default, as a trial worker is given one CPU.
    """

    id = "seed-v3"

    def __init__(self, params: SeedParams | None = None, *, num_threads: int = 1, hand: str = "shadow"):
        if num_threads < 1:
            raise BadInput(f"num_threads must be at least 1, got {num_threads}")
        self.params = SeedParams() if params is None else params
        self.num_threads = num_threads
        #: The registered hand (``ugg.hand.registry``) whose grasps this generator optimises.
        self.hand_id = hand

    def sample(self, obj: ObjectInstance, n: int, seed: int) -> Candidates:
        """``n`` optimised grasps of ``obj`` with their contact anchors (see the module docstring)."""
        if n < 0 or seed < 0:
            raise BadInput(f"n and seed must be non-negative, got n={n}, seed={seed}")
        from ugg.hand.registry import get_hand
        from ugg.seed.synthesis import synthesise
        from ugg.torch_threads import torch_threads

        with torch_threads(self.num_threads):
            poses, anchors = synthesise(get_hand(self.hand_id), obj, n, seed, self.params)
        return Candidates(hand_poses=poses, contact_anchors=anchors)
