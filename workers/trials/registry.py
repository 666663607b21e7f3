"""Versioned trial backend ids → backend classes: lookups over the backends that registered themselves.

An id names a backend *and* its engine settings *and* the protocol version it
runs: a change that can move labels gets a new id, so the ``backend`` column of
a row says exactly what labelled it. ``*-gravity-v1`` run ``gravity-6dir-v1``,
``*-gravity-v2`` run ``gravity-6dir-v2``, and so does ``pybullet-gravity-v2.1``
(the same engine with a sleep rule: an engine change of the same protocol gets
a minor version). Short names (``"sapien"``) resolve to the current version of
that engine, or to that engine's current backend of a given protocol.

Each backend class registers itself (``@register_backend`` in
:mod:`workers.trials.backend`); this module only names the modules that hold
them. Those modules import their engine (sapien, pybullet) on first use, so
importing them to read the registry is cheap.
"""

from __future__ import annotations

import importlib

from ugg.errors import BadInput, UnknownName
from workers.trials.backend import REGISTERED, BackendEntry
from workers.trials.protocol import PROTOCOL_ID, GravityProtocolBase, protocol_by_id, protocol_class

#: The modules whose classes register the backends; a new engine's module is added here, its ids in the module.
BACKEND_MODULES: tuple[str, ...] = ("workers.trials.sapien_backend", "workers.trials.pybullet_backend")

#: The short name of the default engine (``--backend``'s default).
DEFAULT_ENGINE = "sapien"


def registered() -> dict[str, BackendEntry]:
    """Every registered backend by id, in registration order (the backend modules imported first)."""
    for module in BACKEND_MODULES:
        importlib.import_module(module)
    return REGISTERED


def backend_ids() -> tuple[str, ...]:
    """The versioned ids, each selectable."""
    return tuple(registered())


def engines() -> dict[str, dict[str, str]]:
    """Engine short name → protocol id → the backend id the short name resolves to for it (the one
    registered ``current``; older ones of the same protocol stay selectable by their ids)."""
    table: dict[str, dict[str, str]] = {}
    for entry in registered().values():
        table.setdefault(entry.engine, {})
        if entry.current:
            table[entry.engine][entry.protocol] = entry.id
    return table


def aliases() -> dict[str, str]:
    """Short names → the current id of that engine (the one running the default protocol)."""
    return {engine: versions[PROTOCOL_ID] for engine, versions in engines().items() if PROTOCOL_ID in versions}


def backend_names() -> tuple[str, ...]:
    """What ``--backend`` accepts: the short names, then every versioned id."""
    return (*aliases(), *backend_ids())


def default_backend() -> str:
    """The id the default engine's short name resolves to."""
    return aliases()[DEFAULT_ENGINE]


def resolve_backend(name: str, protocol: str | None = None) -> str:
    """The versioned id of ``name`` (an id or a short name); ``KeyError`` listing the known ones.

    With ``protocol`` (a protocol id), a short name resolves to that engine's
    backend for the protocol, and a versioned id must run it (``ValueError``
    otherwise): ``resolve_backend("sapien", "gravity-6dir-v1") == "sapien-gravity-v1"``.
    """
    table = engines()
    if protocol is not None:
        protocol_class(protocol)  # KeyError for an unknown protocol id
        if name in table:
            if protocol not in table[name]:
                raise UnknownName(f"no {name} backend runs {protocol!r}")
            return table[name][protocol]
    resolved = aliases().get(name, name)
    entries = registered()
    if resolved not in entries:
        raise UnknownName(f"unknown trial backend {name!r}; known: {', '.join(backend_names())}")
    if protocol is not None and entries[resolved].protocol != protocol:
        raise BadInput(f"backend {resolved!r} runs {entries[resolved].protocol!r}, not {protocol!r}")
    return resolved


def make_backend(name: str | None = None, protocol: GravityProtocolBase | None = None, **options):
    """A new backend ``name`` (default: :func:`default_backend`) running ``protocol`` (default: its
    protocol version's defaults).

    A short name with a ``protocol`` picks the engine's backend for that
    protocol's version (so replaying a v1 row with ``"pybullet"`` runs
    ``pybullet-gravity-v1``); a versioned id refuses a protocol of another
    version. ``options`` go to the backend's constructor (``slots=``). The
    engine is built on the first ``run``, so making a backend is cheap.
    """
    resolved = resolve_backend(name or default_backend(), None if protocol is None else protocol.id)
    return registered()[resolved].backend_class(protocol, **options)


def backend_protocol(backend: str | None = None) -> str:
    """The protocol id that ``backend`` (an id or a short name; default: :func:`default_backend`) runs."""
    return registered()[resolve_backend(backend or default_backend())].protocol


def default_protocol_json(backend: str | None = None) -> str:
    """The ``protocol_params`` JSON a backend uses by default: its protocol version's defaults."""
    return protocol_by_id(backend_protocol(backend)).to_json()


def protocol_json_for(backend: str, protocol: str | None = None) -> str:
    """The ``protocol_params`` JSON that ``backend`` (an id or a short name) runs under ``protocol``
    (a protocol id; default: the backend's own version). ``ValueError`` for an unknown or mismatched pair."""
    try:
        return default_protocol_json(resolve_backend(backend, protocol))
    except KeyError as exc:
        raise BadInput(exc.args[0]) from None
