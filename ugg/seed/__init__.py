"""The seed optimizer (round 0, DESIGN §7): DexGraspNet's energy minimised on the project's hand.

``SeedParams`` is plain data; ``SeedGenerator`` (torch) is imported on first
use, so reading the parameters does not cost torch's start-up.
"""

from ugg.seed.params import SeedParams

__all__ = ["SeedGenerator", "SeedParams"]


def __getattr__(name: str):
    if name == "SeedGenerator":
        from ugg.seed.generator import SeedGenerator

        return SeedGenerator
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
