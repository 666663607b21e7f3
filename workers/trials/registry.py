"""Versioned trial backend ids → backend classes, loaded only when asked for.

An id names a backend *and* its engine settings: a change that can move labels
gets a new id (``sapien-gravity-v2``), so the ``backend`` column of a row says
exactly what labelled it. Short names (``"sapien"``) resolve to the current
version of that engine.
"""

from __future__ import annotations

import importlib

from workers.trials.protocol import PROTOCOL_ID, GravityProtocol

#: id → "module:Class"; the modules import their engine, so they are imported on demand.
BACKENDS: dict[str, str] = {
    "sapien-gravity-v1": "workers.trials.sapien_backend:SapienGravityBackend",
    "pybullet-gravity-v1": "workers.trials.pybullet_backend:PybulletGravityBackend",
}

#: Short names → the current id of that engine.
ALIASES: dict[str, str] = {"sapien": "sapien-gravity-v1", "pybullet": "pybullet-gravity-v1"}

DEFAULT_BACKEND = "sapien-gravity-v1"


def resolve_backend(name: str) -> str:
    """The versioned id of ``name`` (an id or a short name); ``KeyError`` listing the known ones."""
    resolved = ALIASES.get(name, name)
    if resolved not in BACKENDS:
        raise KeyError(f"unknown trial backend {name!r}; known: {', '.join([*BACKENDS, *ALIASES])}")
    return resolved


def make_backend(name: str = DEFAULT_BACKEND, protocol: GravityProtocol | None = None, **options):
    """A new backend ``name`` running ``protocol`` (default: ``GravityProtocol()``).

    ``options`` go to the backend's constructor (``slots=``). The engine is
    built on the first ``run``, so making a backend is cheap.
    """
    module_name, class_name = BACKENDS[resolve_backend(name)].split(":")
    backend_class = getattr(importlib.import_module(module_name), class_name)
    return backend_class(protocol, **options)


def protocol_from_json(text: str) -> GravityProtocol:
    """The protocol of a ``protocol_params`` value (see :meth:`GravityProtocol.to_json`)."""
    return GravityProtocol.from_json(text)


def default_protocol_json(backend: str = DEFAULT_BACKEND) -> str:
    """The ``protocol_params`` JSON a backend uses by default (the same protocol for every backend)."""
    resolve_backend(backend)
    return GravityProtocol().to_json()


def protocol_json_for(backend: str, protocol: str | None = None) -> str:
    """The ``protocol_params`` JSON of the protocol id ``protocol`` (default: the current protocol) for ``backend``.

    Raises ``ValueError`` naming the known protocol ids for any other id.
    """
    known = {PROTOCOL_ID: default_protocol_json}
    chosen = protocol or PROTOCOL_ID
    if chosen not in known:
        raise ValueError(f"unknown trial protocol {chosen!r}; known: {', '.join(known)}")
    return known[chosen](backend)
