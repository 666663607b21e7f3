"""Gravity-trial labelling (DESIGN §4): one protocol, SAPIEN and PyBullet backends.

Light to import: the engines (sapien, pybullet), torch and mcap are imported by
the backend modules, on first use.

    from workers.trials import make_backend
    backend = make_backend("sapien-gravity-v1")
    labels = backend.run(obj, poses)        # TrialLabels, one row per pose
"""

from workers.trials.labels import LABEL_COLUMNS, STATUS_OK, TrialLabels
from workers.trials.protocol import PROTOCOL_ID, GravityProtocol
from workers.trials.registry import (
    ALIASES,
    BACKENDS,
    DEFAULT_BACKEND,
    default_protocol_json,
    make_backend,
    protocol_from_json,
    protocol_json_for,
    resolve_backend,
)

__all__ = [
    "ALIASES",
    "BACKENDS",
    "DEFAULT_BACKEND",
    "LABEL_COLUMNS",
    "PROTOCOL_ID",
    "STATUS_OK",
    "GravityProtocol",
    "TrialLabels",
    "default_protocol_json",
    "make_backend",
    "protocol_from_json",
    "protocol_json_for",
    "resolve_backend",
]
