"""Generator specs, ``NAME[:DIR][,KEY=VALUE...]``: one parser and one formatter.

A spec names a generator, optionally a folder (a checkpoint, a recording), and
``KEY=VALUE`` overrides of the generator's parameter dataclass. Keys and their
types come from that dataclass's fields (``int``, ``float``, ``str``, ``bool``
and ``X | None``; nested dataclasses by dotted name, ``optimizer.restarts``), so
a field added to the dataclass is a key with nothing else to change. Plain
data: parsing imports nothing but the dataclass.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass
from typing import Any

from ugg.errors import BadInput

_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")


@dataclass(frozen=True)
class GeneratorSpec:
    """A parsed spec: ``name``, ``directory`` (``""`` when the spec names none: ``ugg``, ``ugg:,k=v``),
    the overrides as written, ``(key, text)`` in order, and whether this kind of spec carries a folder
    (``seed:iterations=300`` does not: every item after the name is an override)."""

    name: str
    directory: str = ""
    overrides: tuple[tuple[str, str], ...] = ()
    takes_directory: bool = True

    @classmethod
    def parse(cls, text: str, *, takes_directory: bool = True) -> GeneratorSpec:
        """``ugg:DIR,steps=20`` → ``GeneratorSpec("ugg", "DIR", (("steps", "20"),))``; ``NAME,KEY=VALUE``
        (no colon) reads as ``NAME:,KEY=VALUE``. ``ValueError`` for an item that is not ``KEY=VALUE``."""
        name, colon, rest = text.partition(":")
        directory = ""
        if not colon and "," in name:
            name, _, rest = name.partition(",")
            items = rest.split(",")
        elif not colon:
            items = []
        else:
            items = rest.split(",") if rest or takes_directory else []
            if takes_directory:
                directory = items.pop(0)
        overrides = []
        for item in items:
            key, sep, value = item.partition("=")
            if not sep or not key.strip():
                form = f"{name}[:DIR][,KEY=VALUE...]" if takes_directory else f"{name}[:KEY=VALUE,...]"
                raise BadInput(f"{text!r}: expected {form}, got {item!r}")
            overrides.append((key.strip(), value.strip()))
        return cls(name, directory, tuple(overrides), takes_directory)

    def format(self) -> str:
        """The spec as text; ``parse(format())`` gives it back."""
        items = [f"{key}={value}" for key, value in self.overrides]
        if self.takes_directory and (self.directory or items):
            return f"{self.name}:{','.join([self.directory, *items])}"
        return f"{self.name}:{','.join(items)}" if items else self.name

    def with_overrides(self, **values: Any) -> GeneratorSpec:
        """The spec with ``values`` set: the same keys dropped where the spec had them, the new values
        appended (so a spec that had ``tta_steps=50`` ends ``,tta_steps=0``, as recorded rounds name it)."""
        kept = tuple((key, text) for key, text in self.overrides if key not in values)
        return dataclasses.replace(self, overrides=(*kept, *((key, _text(value)) for key, value in values.items())))


def _text(value: Any) -> str:
    return str(value).lower() if isinstance(value, bool) else str(value)


def field_types(params: type, *, exclude: tuple[str, ...] = ()) -> dict[str, type]:
    """Dotted name → scalar type (``int``, ``float``, ``str``, ``bool``; ``int | None`` as ``int``) of
    every field of the dataclass ``params`` a spec can set, nested dataclasses included."""
    fields: dict[str, type] = {}
    hints = typing.get_type_hints(params)
    for f in dataclasses.fields(params):
        if f.name in exclude:
            continue
        kind = _scalar(hints[f.name])
        if dataclasses.is_dataclass(kind):
            fields.update({f"{f.name}.{k}": v for k, v in field_types(kind).items()})
        elif kind is not None:
            fields[f.name] = kind
    return fields


def _optional(hint: Any) -> bool:
    return typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in typing.get_args(hint)


def _scalar(hint: Any) -> type | None:
    if _optional(hint):
        rest = [arg for arg in typing.get_args(hint) if arg is not type(None)]
        hint = rest[0] if len(rest) == 1 else None
    if hint in (bool, int, float, str) or (isinstance(hint, type) and dataclasses.is_dataclass(hint)):
        return hint
    return None  # tuples, lists, unions: not settable from a spec


_DESCRIBED = {bool: "true or false", int: "a whole number", float: "a number", str: "a word"}


def parse_overrides(spec: GeneratorSpec, params: type, *, exclude: tuple[str, ...] = (),
                    quoted: str | None = None) -> dict[str, Any]:
    """The typed values of ``spec``'s overrides, dotted key → value, checked against the fields of
    ``params``; one-line ``ValueError`` (starting with ``quoted``, default the spec) naming the known keys
    for an unknown key, or the expected type for a bad value."""
    where = spec.format() if quoted is None else quoted
    known = field_types(params, exclude=exclude)
    hints = _optional_keys(params, exclude)
    values: dict[str, Any] = {}
    for key, text in spec.overrides:
        if key not in known:
            raise BadInput(f"'{where}': unknown key {key!r}; KEY=VALUE with KEY one of "
                             f"{', '.join(sorted(known))}")
        kind = known[key]
        if key in hints and text.lower() == "none":
            values[key] = None
            continue
        try:
            values[key] = _convert(kind, text)
        except ValueError:
            raise BadInput(f"'{where}': {key} needs {_DESCRIBED[kind]}, got {text!r}") from None
    return values


def _optional_keys(params: type, exclude: tuple[str, ...]) -> set[str]:
    hints = typing.get_type_hints(params)
    return {f.name for f in dataclasses.fields(params) if f.name not in exclude and _optional(hints[f.name])}


def _convert(kind: type, text: str) -> Any:
    if kind is bool:
        if text.lower() in _TRUE:
            return True
        if text.lower() in _FALSE:
            return False
        raise BadInput(text)
    if kind is str:
        if not text:
            raise BadInput(text)
        return text
    return kind(text)


def with_values(params: Any, values: dict[str, Any]) -> Any:
    """``params`` (a dataclass instance) with the dotted ``values`` replaced; its own checks
    (``__post_init__``) run on every replaced level."""
    for dotted, value in values.items():
        params = _replace(params, dotted, value)
    return params


def _replace(params: Any, dotted: str, value: Any) -> Any:
    name, _, rest = dotted.partition(".")
    if rest:
        value = _replace(getattr(params, name), rest, value)
    return dataclasses.replace(params, **{name: value})
