"""Generator specs (the CLI's ``--generator``) → generator instances.

A spec is ``NAME`` or ``NAME:ARGUMENT``. Each factory imports its generator
only when called, so resolving ``dexgraspnet:DIR`` never imports torch.
"""

from __future__ import annotations

from collections.abc import Callable

from ugg.generators.base import Generator, GeneratorIdentity


def _numeric_fields(params: object, prefix: str = "") -> dict[str, type]:
    """Dotted name -> int or float of every numeric field of the dataclass ``params``,
    nested dataclasses included (``optimizer.restarts``, ``weights.pen``)."""
    import dataclasses

    fields: dict[str, type] = {}
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        if dataclasses.is_dataclass(value):
            fields.update(_numeric_fields(value, f"{prefix}{f.name}."))
        elif type(value) in (int, float):
            fields[prefix + f.name] = type(value)
    return fields


def _with_override(params: object, dotted: str, value: int | float) -> object:
    import dataclasses

    name, _, rest = dotted.partition(".")
    if rest:
        value = _with_override(getattr(params, name), rest, value)
    return dataclasses.replace(params, **{name: value})


def seed_params(argument: str | None):
    """The ``SeedParams`` of ``seed`` or ``seed:iterations=100,optimizer.restarts=3``: numeric fields
    overridden, nested ones by dotted name. Plain data, no torch: the CLI checks a spec with it."""
    from ugg.seed.params import SeedParams

    params = SeedParams()
    if not argument:
        return params
    numeric = _numeric_fields(params)
    for item in argument.split(","):
        key, sep, text = item.partition("=")
        if not sep or key not in numeric:
            raise ValueError(f"'seed:{argument}': expected KEY=VALUE pairs with KEY one of {', '.join(sorted(numeric))}")
        try:
            value = numeric[key](text)
        except ValueError:
            raise ValueError(f"'seed:{argument}': {key} needs a number, got {text!r}") from None
        try:
            params = _with_override(params, key, value)
        except ValueError as exc:
            raise ValueError(f"'seed:{argument}': {exc}") from None
    return params


def _seed(argument: str | None) -> Generator:
    from ugg.seed.generator import SeedGenerator

    return SeedGenerator(seed_params(argument))


def _dexgraspnet(argument: str | None) -> Generator:
    if not argument:
        raise ValueError("the 'dexgraspnet' generator needs a folder: 'dexgraspnet:DIR'")
    from ugg.generators.dexgraspnet import DexGraspNetReplay

    return DexGraspNetReplay(argument)


def _ugg(argument: str | None) -> Generator:
    """``ugg`` (the checkpoint shipped in ``ugg/checkpoints/gen-default``) or ``ugg:DIR`` (a
    ``ugg-generator`` checkpoint folder), either with comma-separated overrides:
    ``ugg:DIR,sampler=ddpm,steps=200,tta_steps=0`` or ``ugg:,sampler=ddim`` for the shipped one.
    Keys: ``sampler`` (ddpm|ddim; alone it brings that sampler's default steps, DDPM 200,
    DDIM 20), ``steps``, ``eta``, ``tta_steps``, ``tta_learning_rate``, the TTA loss weights
    ``tta_pen``, ``tta_spen``, ``tta_joint``, ``tta_cont``, ``tta_anchors`` (mesh|generated: what
    TTA pulls the contacts to, the generated anchors moved onto the object's mesh or as they come),
    and ``batch_size``.
    The folder is everything before the first comma."""
    import dataclasses

    from ugg.gen.generator import SHIPPED_CHECKPOINT, UGGGenerator, UGGParams

    directory, *items = (argument or "").split(",")
    fields = {f.name: f.type for f in dataclasses.fields(UGGParams) if f.name != "checkpoint"}
    parse = {"int": int, "float": float, "str": str}
    overrides: dict[str, object] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or key not in fields:
            raise ValueError(f"'ugg:{argument}': expected DIR,KEY=VALUE,... with KEY one of {', '.join(sorted(fields))}")
        try:
            overrides[key] = parse[str(fields[key])](text)
        except ValueError:
            raise ValueError(f"'ugg:{argument}': {key} needs a {fields[key]}, got {text!r}") from None
    return UGGGenerator(directory or SHIPPED_CHECKPOINT, **overrides)


#: name → (spec form shown to users, factory).
_FACTORIES: dict[str, tuple[str, Callable[[str | None], Generator]]] = {
    "seed": ("seed", _seed),
    "dexgraspnet": ("dexgraspnet:DIR", _dexgraspnet),
    "ugg": ("ugg[:DIR][,KEY=VALUE...]", _ugg),
}

#: The spec forms ``make_generator`` accepts, for help texts and error messages.
KNOWN_SPECS: tuple[str, ...] = tuple(form for form, _ in _FACTORIES.values())


def make_generator(spec: str) -> Generator:
    """The generator a spec names: ``seed`` (seed-v3, default params), ``dexgraspnet:DIR`` (replay)
    or ``ugg[:DIR][,KEY=VALUE...]`` (ugg-v2 from a checkpoint, see ``_ugg``).

    Raises ``ValueError`` naming the known spec forms for anything else.
    """
    name, _, argument = spec.partition(":")
    if name not in _FACTORIES:
        raise ValueError(f"unknown generator spec {spec!r}; known: {', '.join(KNOWN_SPECS)}")
    return _FACTORIES[name][1](argument or None)


#: name → a check of the spec's argument that is cheaper than building the generator (no torch);
#: a name without one is checked by building it (cheap for the replay).
_CHECKS: dict[str, Callable[[str | None], object]] = {"seed": seed_params}


def check_generator(spec: str) -> None:
    """Raise ``ValueError`` (the same message ``make_generator`` would give) for an unknown or
    malformed spec, without the cost of building the generator where a cheaper check exists."""
    name, _, argument = spec.partition(":")
    if name in _CHECKS:
        _CHECKS[name](argument or None)
    else:
        make_generator(spec)


def describe_generator(spec: str) -> GeneratorIdentity:
    """The identity and resources of the generator a spec names, as data.

    The seed optimiser and the replay are cheap to construct (no weights), so
    their identity is read off an instance; a checkpointed generator reads its
    config only. Raises ``ValueError`` for an unknown or malformed spec.
    """
    return make_generator(spec).identity(spec)


def build_generator(identity: GeneratorIdentity) -> Generator:
    """The generator of ``identity``, built in a sampling worker; refuses one that came out different
    (e.g. a checkpoint replaced between the driver's check and the worker's load)."""
    generator = make_generator(identity.spec)
    built = generator.identity(identity.spec)
    if built != identity:
        raise ValueError(f"generator {identity.spec!r} changed since the round was planned: {identity} != {built}")
    return generator
