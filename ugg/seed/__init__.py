"""The seed optimizer (round 0, DESIGN §7): DexGraspNet's energy minimised on the project's hand."""

from ugg.seed.generator import SeedGenerator, SeedParams

__all__ = ["SeedGenerator", "SeedParams"]
