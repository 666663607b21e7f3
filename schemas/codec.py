"""One codec for the JSON documents of the schemas (manifests, versions) and the configs they hold.

A document is a dataclass; :func:`to_data` writes it as JSON-native data and :func:`from_data`
reads it back, both from the dataclass's fields and their type hints (nested dataclasses, ``list``,
``tuple``, ``dict[str, X]``, ``X | None``, ``int``/``float``/``str``/``bool``, ``Any``), so a field
is declared once. A class whose file keeps older key names maps them in ``JSON_NAMES`` (field →
key). :func:`read_document` and :func:`decoding` are the envelope every reader shares: one
``ERROR`` naming the file for bad JSON, another major version or a missing or mistyped field.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from schemas.version import major


def to_data(value: Any) -> Any:
    """``value`` as JSON-native data: dataclasses as dicts of their fields (renamed by ``JSON_NAMES``),
    tuples as lists, everything else as it is."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        names = getattr(type(value), "JSON_NAMES", {})
        return {names.get(f.name, f.name): to_data(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, list | tuple):
        return [to_data(v) for v in value]
    if isinstance(value, dict):
        return {k: to_data(v) for k, v in value.items()}
    return value


def from_data(kind: Any, data: Any) -> Any:
    """``data`` read as ``kind`` (a dataclass or a type hint): ``KeyError`` naming a missing field,
    ``TypeError``/``ValueError`` for a value of the wrong shape."""
    if isinstance(kind, type) and dataclasses.is_dataclass(kind):
        if not isinstance(data, dict):
            raise TypeError(f"{kind.__name__}: expected an object, got {type(data).__name__}")
        hints = typing.get_type_hints(kind)
        names = getattr(kind, "JSON_NAMES", {})
        values = {}
        for f in dataclasses.fields(kind):
            if not f.init:
                continue
            key = names.get(f.name, f.name)
            if key in data:
                values[f.name] = from_data(hints[f.name], data[key])
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise KeyError(key)
        return kind(**values)
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin in (typing.Union, types.UnionType):
        if data is None and type(None) in args:
            return None
        rest = [a for a in args if a is not type(None)]
        return from_data(rest[0], data) if len(rest) == 1 else data
    if origin in (list, tuple):
        if not isinstance(data, list | tuple):
            raise TypeError(f"expected a list, got {type(data).__name__}")
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            return tuple(from_data(a, v) for a, v in zip(args, data, strict=True))
        items = [from_data(args[0] if args else Any, v) for v in data]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(data, dict):
            raise TypeError(f"expected an object, got {type(data).__name__}")
        value_kind = args[1] if len(args) == 2 else Any
        return {str(k): from_data(value_kind, v) for k, v in data.items()}
    if kind in (int, float, str, bool):
        return kind(data)
    if kind is dict:
        return dict(data)
    return data


def read_document(text: str, source: str, error: type[ValueError], *, version_key: str, expected: str, what: str,
                  advice: str = "") -> dict[str, Any]:
    """The top-level object of a JSON document whose ``version_key`` has ``expected``'s major version;
    another version is refused as ``"{source}: {what} {version}, this code reads {expected}{advice}"``."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{source}: not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise error(f"{source}: expected an object at the top level")
    if version_key not in data:
        raise error(f"{source}: missing field {version_key!r}")
    version = str(data[version_key])
    if major(version) != major(expected):
        raise error(f"{source}: {what} {version}, this code reads {expected}{advice}")
    return data


@contextmanager
def decoding(source: str, error: type[ValueError]) -> Iterator[None]:
    """Turn a missing or mistyped field met while reading ``source`` into one ``error`` naming the file."""
    try:
        yield
    except KeyError as exc:
        raise error(f"{source}: missing field {exc}") from None
    except (TypeError, ValueError) as exc:
        if isinstance(exc, error):
            raise
        raise error(f"{source}: {exc}") from None
