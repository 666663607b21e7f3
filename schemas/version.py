"""The schema version, written into every Parquet file and manifest.

Bump the major part on a breaking change (a column removed, renamed or
retyped); readers refuse files of another major version. Bump the minor part
when columns are added that readers fill with nulls in older files.

1.1: ``grasps`` gains ``hand`` and ``hand_digest`` (null in 1.0 shards, whose rows
are ShadowHand rows), and its pose columns are as wide as the row's hand.
"""

SCHEMA_VERSION = "1.1"
SCHEMA_VERSION_KEY = b"ugg.schema_version"
TABLE_NAME_KEY = b"ugg.table"


def major(version: str) -> int:
    return int(version.split(".", 1)[0])
