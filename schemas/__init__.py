"""Arrow schemas of every table and manifest, the schema version, and validation.

Names are resolved lazily, so that reading ``schemas.version`` (the CLI's
``version`` command) does not import pyarrow.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "ERRORS": "schemas.tables",
    "GRASPS": "schemas.tables",
    "GRASPS_TIMING_COLUMNS": "schemas.tables",
    "OBJECTS": "schemas.tables",
    "TABLES": "schemas.tables",
    "SchemaError": "schemas.tables",
    "empty": "schemas.tables",
    "grasps_schema": "schemas.tables",
    "grasps_schema_of": "schemas.tables",
    "grasps_width": "schemas.tables",
    "validate": "schemas.tables",
    "SCHEMA_VERSION": "schemas.version",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'schemas' has no attribute '{name}'")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
