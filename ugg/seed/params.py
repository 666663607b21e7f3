"""The seed optimiser's parameters, as plain data (no torch).

Kept apart from the optimiser so that the command line can check a
``--generator seed:KEY=VALUE`` spec, and a round record its parameters,
without importing torch (seconds at start-up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ugg.errors import BadInput


@dataclass(frozen=True)
class EnergyWeights:
    """Weights of the terms; the defaults are DexGraspNet's (E_fc has weight 1 there)."""

    fc: float = 1.0
    dis: float = 100.0
    pen: float = 100.0
    spen: float = 10.0
    joints: float = 1.0


@dataclass(frozen=True)
class AdamRestarts:
    """``restarts`` runs of ``iterations // restarts`` Adam steps each, starting at ``learning_rate``.

    Adam's step is about ``learning_rate`` per pose coordinate, so 0.005 moves
    the palm by millimetres and the joints by a third of a degree per step.
    """

    restarts: int = 2
    learning_rate: float = 0.005

    def __post_init__(self) -> None:
        if self.restarts < 1 or not self.learning_rate > 0:
            raise BadInput(f"invalid Adam restarts: {self}")


@dataclass(frozen=True)
class SeedParams:
    """Everything that determines ``seed-v3``'s output (recorded as ``generator_params``).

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
            raise BadInput(f"invalid seed params: {self}")
