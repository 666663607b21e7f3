"""Grasp generators behind one interface (seed optimizer, DexGraspNet replay, later UGG).

Importing this package does not import torch; ``make_generator`` imports a
generator's dependencies only when that generator is made.
"""

from ugg.generators.base import Candidates, Generator, GeneratorIdentity
from ugg.generators.registry import (
    KNOWN_SPECS,
    build_generator,
    check_generator,
    describe_generator,
    make_generator,
    parse_spec,
)
from ugg.generators.spec import GeneratorSpec

__all__ = [
    "KNOWN_SPECS", "Candidates", "Generator", "GeneratorIdentity", "GeneratorSpec", "build_generator", "check_generator",
    "describe_generator", "make_generator", "parse_spec",
]
