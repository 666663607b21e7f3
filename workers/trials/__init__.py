"""Gravity-trial labelling (DESIGN §4): one protocol, SAPIEN and PyBullet backends.

Light to import: the engines (sapien, pybullet), torch and mcap are imported by
the backend modules, on first use.

    from workers.trials import make_backend
    backend = make_backend("sapien-gravity-v2")   # or make_backend() for the default
    labels = backend.run(obj, poses)        # TrialLabels, one row per pose

Protocols by id: ``protocol_by_id("gravity-6dir-v1")``; ``make_backend("sapien",
protocol)`` picks the SAPIEN backend of that protocol's version, and
``resolve_backend("sapien", "gravity-6dir-v1")`` names it.
"""

from workers.trials.labels import LABEL_COLUMNS, STATUS_OK, TrialLabels
from workers.trials.protocol import (
    PROTOCOL_ID,
    PROTOCOLS,
    GravityProtocol,
    GravityProtocolBase,
    GravityProtocolV1,
    GravityProtocolV2,
    protocol_by_id,
    protocol_from_json,
)
from workers.trials.registry import (
    aliases,
    backend_ids,
    backend_names,
    backend_protocol,
    default_backend,
    default_protocol_json,
    make_backend,
    protocol_json_for,
    resolve_backend,
)

__all__ = [
    "LABEL_COLUMNS",
    "PROTOCOLS",
    "PROTOCOL_ID",
    "STATUS_OK",
    "GravityProtocol",
    "GravityProtocolBase",
    "GravityProtocolV1",
    "GravityProtocolV2",
    "TrialLabels",
    "aliases",
    "backend_ids",
    "backend_names",
    "backend_protocol",
    "default_backend",
    "default_protocol_json",
    "make_backend",
    "protocol_by_id",
    "protocol_from_json",
    "protocol_json_for",
    "resolve_backend",
]
