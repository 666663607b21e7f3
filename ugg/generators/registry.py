"""Generator specs (the CLI's ``--generator``) → generator instances.

A spec is ``NAME[:DIR][,KEY=VALUE...]`` (:mod:`ugg.generators.spec` parses and
formats it). Each factory imports its generator only when called, so resolving
``dexgraspnet:DIR`` never imports torch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from ugg.errors import BadInput
from ugg.generators.base import Generator, GeneratorIdentity
from ugg.generators.spec import GeneratorSpec, parse_overrides, with_values


def seed_params(spec: GeneratorSpec):
    """The ``SeedParams`` of ``seed`` or ``seed:iterations=100,optimizer.restarts=3``: scalar fields
    overridden, nested ones by dotted name. Plain data, no torch: the CLI checks a spec with it."""
    from ugg.seed.params import SeedParams

    values = parse_overrides(spec, SeedParams)
    try:
        return with_values(SeedParams(), values)
    except ValueError as exc:
        raise BadInput(f"'{spec.format()}': {exc}") from None


def _seed(spec: GeneratorSpec, hand: str) -> Generator:
    from ugg.seed.generator import SeedGenerator

    return SeedGenerator(seed_params(spec), hand=hand)


def _only_shadow(name: str, hand: str) -> None:
    if hand != "shadow":
        raise BadInput(f"the '{name}' generator gives ShadowHand grasps (hand 'shadow'), not hand {hand!r}")


def _dexgraspnet(spec: GeneratorSpec, hand: str) -> Generator:
    if not spec.directory or spec.overrides:
        raise BadInput("the 'dexgraspnet' generator needs a folder and takes no KEY=VALUE: 'dexgraspnet:DIR'")
    _only_shadow("dexgraspnet", hand)
    from ugg.generators.dexgraspnet import DexGraspNetReplay

    return DexGraspNetReplay(spec.directory)


def ugg_overrides(spec: GeneratorSpec, quoted: str | None = None) -> dict[str, object]:
    """The typed ``UGGParams`` overrides of a ``ugg`` spec (every field but ``checkpoint``, which is the
    folder's weights). Imports torch (the params live beside the generator)."""
    from ugg.gen.generator import UGGParams

    return parse_overrides(spec, UGGParams, exclude=("checkpoint",), quoted=quoted)


def _ugg(spec: GeneratorSpec, hand: str) -> Generator:
    """``ugg`` (the checkpoint shipped in ``ugg/checkpoints/gen-default``) or ``ugg:DIR`` (a
    ``ugg-generator`` checkpoint folder), either with comma-separated overrides of ``UGGParams``:
    ``ugg:DIR,sampler=ddpm,steps=200,tta_steps=0`` or ``ugg:,sampler=ddim`` for the shipped one
    (``sampler`` alone brings that sampler's default steps, DDPM 200, DDIM 20).
    The folder is everything before the first comma."""
    from ugg.gen.generator import SHIPPED_CHECKPOINT, UGGGenerator

    generator = UGGGenerator(spec.directory or SHIPPED_CHECKPOINT, **ugg_overrides(spec))
    if generator.hand_id != hand:
        raise BadInput(f"generator checkpoint {spec.directory or 'ugg (shipped)'} is for hand "
                         f"{generator.hand_id!r}, not {hand!r}")
    return generator


@dataclass(frozen=True)
class GeneratorKind:
    """One registered generator: the spec form users see, whether the spec carries a folder, the factory,
    and, where one exists, a check cheaper than building it (no torch, no weights)."""

    form: str
    takes_directory: bool
    factory: Callable[[GeneratorSpec, str], Generator]
    check: Callable[[GeneratorSpec], object] | None = None


#: name → how to parse, build and check it; a new generator is one entry here (its factory imports it).
GENERATORS: dict[str, GeneratorKind] = {
    "seed": GeneratorKind("seed[:KEY=VALUE...]", False, _seed, seed_params),
    "dexgraspnet": GeneratorKind("dexgraspnet:DIR", True, _dexgraspnet),
    "ugg": GeneratorKind("ugg[:DIR][,KEY=VALUE...]", True, _ugg),
}

#: The spec forms ``make_generator`` accepts, for help texts and error messages.
KNOWN_SPECS: tuple[str, ...] = tuple(kind.form for kind in GENERATORS.values())


def parse_spec(text: str) -> tuple[GeneratorKind, GeneratorSpec]:
    """The registered kind and the parsed spec of ``text``; ``ValueError`` naming the known forms."""
    name = text.split(":", 1)[0].split(",", 1)[0]
    if name not in GENERATORS:
        raise BadInput(f"unknown generator spec {text!r}; known: {', '.join(KNOWN_SPECS)}")
    kind = GENERATORS[name]
    return kind, GeneratorSpec.parse(text, takes_directory=kind.takes_directory)


def make_generator(spec: str, hand: str = "shadow") -> Generator:
    """The generator a spec names for the registered hand ``hand``: ``seed[:KEY=VALUE...]`` (seed-v3,
    any hand), ``dexgraspnet:DIR`` (replay, ShadowHand) or ``ugg[:DIR][,KEY=VALUE...]`` (ugg-v2 from a
    checkpoint, the checkpoint's hand; see ``_ugg``).

    Raises ``ValueError`` naming the known spec forms for anything else, or one line naming both
    hands for a generator of another hand.
    """
    kind, parsed = parse_spec(spec)
    return kind.factory(parsed, hand)


def check_generator(spec: str, hand: str = "shadow") -> None:
    """Raise ``ValueError`` (the same message ``make_generator`` would give) for an unknown or
    malformed spec, without the cost of building the generator where a cheaper check exists."""
    kind, parsed = parse_spec(spec)
    if kind.check is not None:
        kind.check(parsed)
        if parsed.name == "dexgraspnet":
            _only_shadow("dexgraspnet", hand)
    else:
        kind.factory(parsed, hand)


def describe_generator(spec: str, hand: str = "shadow") -> GeneratorIdentity:
    """The identity and resources of the generator a spec names, as data.

    The seed optimiser and the replay are cheap to construct (no weights), so
    their identity is read off an instance; a checkpointed generator reads its
    config only. Raises ``ValueError`` for an unknown or malformed spec.
    """
    return make_generator(spec, hand).identity(spec)


def build_generator(identity: GeneratorIdentity) -> Generator:
    """The generator of ``identity``, built in a sampling worker; refuses one that came out different
    (e.g. a checkpoint replaced between the driver's check and the worker's load)."""
    generator = make_generator(identity.spec, identity.hand)
    built = generator.identity(identity.spec)
    if built != identity:
        raise BadInput(f"generator {identity.spec!r} changed since the round was planned: {identity} != {built}")
    return generator
