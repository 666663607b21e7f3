"""Arrow schemas of every table and manifest, the schema version, and validation."""

from schemas.tables import ERRORS, GRASPS, GRASPS_TIMING_COLUMNS, OBJECTS, TABLES, SchemaError, empty, validate
from schemas.version import SCHEMA_VERSION

__all__ = [
    "ERRORS",
    "GRASPS",
    "GRASPS_TIMING_COLUMNS",
    "OBJECTS",
    "SCHEMA_VERSION",
    "TABLES",
    "SchemaError",
    "empty",
    "validate",
]
