"""The schema version, written into every Parquet file and manifest.

Bump the major part on a breaking change (a column removed, renamed or
retyped); readers refuse files of another major version.
"""

SCHEMA_VERSION = "1.0"
SCHEMA_VERSION_KEY = b"ugg.schema_version"
TABLE_NAME_KEY = b"ugg.table"


def major(version: str) -> int:
    return int(version.split(".", 1)[0])
