"""Versioned trial backend ids → backend classes, loaded only when asked for.

An id names a backend *and* its engine settings *and* the protocol version it
runs: a change that can move labels gets a new id, so the ``backend`` column of
a row says exactly what labelled it. ``*-gravity-v1`` run ``gravity-6dir-v1``,
``*-gravity-v2`` run ``gravity-6dir-v2``, and so does ``pybullet-gravity-v2.1``
(the same engine with a sleep rule: an engine change of the same protocol gets
a minor version). Short names (``"sapien"``) resolve to the current version of
that engine, or to that engine's current backend of a given protocol.
"""

from __future__ import annotations

import importlib

from workers.trials.protocol import PROTOCOL_ID, GravityProtocolBase, protocol_by_id, protocol_class

#: id → "module:Class"; the modules import their engine, so they are imported on demand.
BACKENDS: dict[str, str] = {
    "sapien-gravity-v1": "workers.trials.sapien_backend:SapienGravityBackendV1",
    "pybullet-gravity-v1": "workers.trials.pybullet_backend:PybulletGravityBackendV1",
    "sapien-gravity-v2": "workers.trials.sapien_backend:SapienGravityBackend",
    "pybullet-gravity-v2": "workers.trials.pybullet_backend:PybulletGravityBackend",
    "pybullet-gravity-v2.1": "workers.trials.pybullet_backend:PybulletGravityBackendV2_1",
}

#: The protocol id each backend id runs.
BACKEND_PROTOCOLS: dict[str, str] = {
    "sapien-gravity-v1": "gravity-6dir-v1",
    "pybullet-gravity-v1": "gravity-6dir-v1",
    "sapien-gravity-v2": "gravity-6dir-v2",
    "pybullet-gravity-v2": "gravity-6dir-v2",
    "pybullet-gravity-v2.1": "gravity-6dir-v2",
}

#: Engine short name → protocol id → the backend id a short name resolves to: the engine's newest
#: backend of that protocol (older ones of the same protocol stay selectable by their ids).
ENGINES: dict[str, dict[str, str]] = {
    "sapien": {"gravity-6dir-v1": "sapien-gravity-v1", "gravity-6dir-v2": "sapien-gravity-v2"},
    "pybullet": {"gravity-6dir-v1": "pybullet-gravity-v1", "gravity-6dir-v2": "pybullet-gravity-v2.1"},
}

#: Short names → the current id of that engine (the one running the default protocol).
ALIASES: dict[str, str] = {engine: versions[PROTOCOL_ID] for engine, versions in ENGINES.items()}

DEFAULT_BACKEND = ALIASES["sapien"]


def resolve_backend(name: str, protocol: str | None = None) -> str:
    """The versioned id of ``name`` (an id or a short name); ``KeyError`` listing the known ones.

    With ``protocol`` (a protocol id), a short name resolves to that engine's
    backend for the protocol, and a versioned id must run it (``ValueError``
    otherwise): ``resolve_backend("sapien", "gravity-6dir-v1") == "sapien-gravity-v1"``.
    """
    if protocol is not None:
        protocol_class(protocol)  # KeyError for an unknown protocol id
        if name in ENGINES:
            if protocol not in ENGINES[name]:
                raise KeyError(f"no {name} backend runs {protocol!r}")
            return ENGINES[name][protocol]
    resolved = ALIASES.get(name, name)
    if resolved not in BACKENDS:
        raise KeyError(f"unknown trial backend {name!r}; known: {', '.join([*BACKENDS, *ALIASES])}")
    if protocol is not None and BACKEND_PROTOCOLS[resolved] != protocol:
        raise ValueError(f"backend {resolved!r} runs {BACKEND_PROTOCOLS[resolved]!r}, not {protocol!r}")
    return resolved


def make_backend(name: str = DEFAULT_BACKEND, protocol: GravityProtocolBase | None = None, **options):
    """A new backend ``name`` running ``protocol`` (default: its protocol version's defaults).

    A short name with a ``protocol`` picks the engine's backend for that
    protocol's version (so replaying a v1 row with ``"pybullet"`` runs
    ``pybullet-gravity-v1``); a versioned id refuses a protocol of another
    version. ``options`` go to the backend's constructor (``slots=``). The
    engine is built on the first ``run``, so making a backend is cheap.
    """
    resolved = resolve_backend(name, None if protocol is None else protocol.id)
    module_name, class_name = BACKENDS[resolved].split(":")
    backend_class = getattr(importlib.import_module(module_name), class_name)
    return backend_class(protocol, **options)


def backend_protocol(backend: str = DEFAULT_BACKEND) -> str:
    """The protocol id that ``backend`` (an id or a short name) runs."""
    return BACKEND_PROTOCOLS[resolve_backend(backend)]


def default_protocol_json(backend: str = DEFAULT_BACKEND) -> str:
    """The ``protocol_params`` JSON a backend uses by default: its protocol version's defaults."""
    return protocol_by_id(backend_protocol(backend)).to_json()


def protocol_json_for(backend: str, protocol: str | None = None) -> str:
    """The ``protocol_params`` JSON that ``backend`` (an id or a short name) runs under ``protocol``
    (a protocol id; default: the backend's own version). ``ValueError`` for an unknown or mismatched pair."""
    try:
        return default_protocol_json(resolve_backend(backend, protocol))
    except KeyError as exc:
        raise ValueError(exc.args[0]) from None
