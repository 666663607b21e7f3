"""Explicit Arrow schemas of the dataset tables and their validation.

Three tables: ``objects`` (the catalogue, one row per object and scale),
``grasps`` (labelled candidates, the shards) and ``errors`` (quarantined inputs
and failed work). Each schema carries its table name and the schema version in
its metadata, so a Parquet file says what it is.

The ``grasps`` table's pose columns are as wide as the hand of its rows
(``hand_pose``: 3 + 6 + the hand's joints; ``squeezed_qpos``: the joints):
:func:`grasps_schema` gives the schema for a joint count, ``GRASPS`` is the
ShadowHand's (22 joints, 31 floats; the only hand before schema 1.1). Since 1.1
a row names its hand (``hand``: the registry id, ``hand_digest``: 16 hex of the
sha256 of the hand's MJCF files); both are null in shards of schema 1.0, which
are ShadowHand rows. A shard holds the rows of one hand.
"""

from __future__ import annotations

import pyarrow as pa

from schemas.version import SCHEMA_VERSION, SCHEMA_VERSION_KEY, TABLE_NAME_KEY, major
from ugg.conventions import N_CONTACTS, N_POINTS, N_ROT6D, N_TRANSLATION

N_DIRECTIONS = 6


def _fixed(value_type: pa.DataType, size: int) -> pa.DataType:
    return pa.list_(value_type, size)


def _with_metadata(name: str, fields: list[pa.Field]) -> pa.Schema:
    return pa.schema(fields, metadata={TABLE_NAME_KEY: name.encode(), SCHEMA_VERSION_KEY: SCHEMA_VERSION.encode()})


OBJECTS = _with_metadata(
    "objects",
    [
        pa.field("object_id", pa.string(), nullable=False),
        pa.field("source", pa.string(), nullable=False),
        pa.field("name", pa.string(), nullable=False),
        pa.field("scale", pa.float32(), nullable=False),
        # Surface points in the scaled object frame, (N_POINTS, 3), metres.
        pa.field("points", _fixed(_fixed(pa.float32(), 3), N_POINTS), nullable=False),
        # Outward unit normals at those points.
        pa.field("normals", _fixed(_fixed(pa.float32(), 3), N_POINTS), nullable=False),
        pa.field("point_seed", pa.int64(), nullable=False),
        # Root-relative paths of the normalised mesh and its convex parts.
        pa.field("mesh_ref", pa.string(), nullable=False),
        pa.field("parts_ref", pa.string(), nullable=False),
        pa.field("parts_count", pa.int32(), nullable=False),
        pa.field("parts_method", pa.string(), nullable=False),
        # [min x, min y, min z, max x, max y, max z] at this scale, metres.
        pa.field("bbox", _fixed(pa.float32(), 6), nullable=False),
        pa.field("volume_m3", pa.float32(), nullable=False),
        pa.field("watertight", pa.bool_(), nullable=False),
        pa.field("prepare_params", pa.string(), nullable=False),
        pa.field("decompose_params", pa.string(), nullable=False),
    ],
)

def grasps_schema(n_joints: int) -> pa.Schema:
    """The ``grasps`` schema for rows of a hand with ``n_joints`` joints (cached per width)."""
    if n_joints not in _GRASPS_BY_WIDTH:
        if not (isinstance(n_joints, int) and n_joints >= 1):
            raise ValueError(f"a hand has at least one joint, got {n_joints!r}")
        _GRASPS_BY_WIDTH[n_joints] = _grasps_schema(n_joints)
    return _GRASPS_BY_WIDTH[n_joints]


def _grasps_schema(n_joints: int) -> pa.Schema:
    return _with_metadata(
    "grasps",
    [
        pa.field("grasp_id", pa.string(), nullable=False),
        pa.field("object_id", pa.string(), nullable=False),
        pa.field("object_name", pa.string(), nullable=False),
        pa.field("scale", pa.float32(), nullable=False),
        pa.field("round", pa.int32(), nullable=False),
        pa.field("shard", pa.int32(), nullable=False),
        pa.field("generator", pa.string(), nullable=False),
        pa.field("generator_params", pa.string(), nullable=False),
        pa.field("seed", pa.int64(), nullable=False),
        # The hand (registry id) and 16 hex of its MJCF digest; null only in shards of schema 1.0 (ShadowHand).
        pa.field("hand", pa.string(), nullable=True),
        pa.field("hand_digest", pa.string(), nullable=True),
        pa.field("hand_pose", _fixed(pa.float32(), N_TRANSLATION + N_ROT6D + n_joints), nullable=False),
        pa.field("contact_anchors", _fixed(pa.float32(), 3 * N_CONTACTS), nullable=True),
        pa.field("disc_score", pa.float32(), nullable=True),
        pa.field("backend", pa.string(), nullable=False),
        pa.field("protocol", pa.string(), nullable=False),
        pa.field("protocol_params", pa.string(), nullable=False),
        pa.field("squeezed_qpos", _fixed(pa.float32(), n_joints), nullable=False),
        pa.field("dir_contact", _fixed(pa.bool_(), N_DIRECTIONS), nullable=False),
        pa.field("dir_held", _fixed(pa.bool_(), N_DIRECTIONS), nullable=False),
        pa.field("dir_displacement_m", _fixed(pa.float32(), N_DIRECTIONS), nullable=False),
        pa.field("dir_rotation_deg", _fixed(pa.float32(), N_DIRECTIONS), nullable=False),
        pa.field("max_penetration_m", pa.float32(), nullable=False),
        pa.field("pen_sum_m", pa.float32(), nullable=False),
        pa.field("success", pa.bool_(), nullable=False),
        pa.field("success_all6", pa.bool_(), nullable=False),
        pa.field("sim_time_s", pa.float32(), nullable=False),
        pa.field("status", pa.string(), nullable=False),
    ],
    )


_GRASPS_BY_WIDTH: dict[int, pa.Schema] = {}

#: The joints of the ShadowHand, the default hand, whose rows every shard of schema 1.0 holds
#: (checked against the registry's ShadowHand in tests/schemas).
SHADOW_JOINTS = 22
#: The ShadowHand's ``grasps`` schema (``grasps_schema(hand.n_joints)`` for another hand).
GRASPS = grasps_schema(SHADOW_JOINTS)

#: Columns that measure the machine, not the grasp: excluded from determinism checks.
GRASPS_TIMING_COLUMNS: tuple[str, ...] = ("sim_time_s",)

ERRORS = _with_metadata(
    "errors",
    [
        pa.field("stage", pa.string(), nullable=False),
        pa.field("input", pa.string(), nullable=False),
        pa.field("object_id", pa.string(), nullable=True),
        pa.field("reason", pa.string(), nullable=False),
        # First 16 hex of sha256 of the traceback text: groups identical failures.
        pa.field("traceback_digest", pa.string(), nullable=True),
        pa.field("time", pa.timestamp("us", tz="UTC"), nullable=False),
    ],
)

TABLES: dict[str, pa.Schema] = {"objects": OBJECTS, "grasps": GRASPS, "errors": ERRORS}


class SchemaError(ValueError):
    """A table does not match its schema; the message names the first offending column."""

    def __init__(self, table: str, column: str | None, reason: str):
        self.table = table
        self.column = column
        where = f"column '{column}'" if column else "table metadata"
        super().__init__(f"{table}: {where}: {reason}")


def _table_name(schema: pa.Schema) -> str | None:
    meta = schema.metadata or {}
    name = meta.get(TABLE_NAME_KEY)
    return name.decode() if name else None


def validate(table: pa.Table, expected: str | pa.Schema | None = None, *, check_metadata: bool = True) -> pa.Table:
    """Check ``table`` against its schema and return it unchanged.

    ``expected`` is a table name (``"grasps"``), a schema, or ``None`` to read
    the table name from the table's own metadata. Columns are checked in schema
    order for presence, type and nulls; the first mismatch raises
    :class:`SchemaError` naming that column. Extra columns are refused too, so
    a typo cannot pass as a new column.
    """
    if expected is None:
        name = _table_name(table.schema)
        if name not in TABLES:
            raise SchemaError("<unknown>", None, "no ugg table name in the metadata; pass the expected table")
        schema = TABLES[name]
    elif isinstance(expected, str):
        if expected not in TABLES:
            raise ValueError(f"unknown table '{expected}'; known: {', '.join(TABLES)}")
        schema = TABLES[expected]
    else:
        schema = expected
    if schema is GRASPS:  # the grasps table is as wide as its hand
        schema = grasps_schema_of(table.schema)
    name = _table_name(schema) or "<table>"

    for field in schema:
        index = table.schema.get_field_index(field.name)
        if index < 0:
            raise SchemaError(name, field.name, "missing")
        actual = table.schema.field(index)
        if actual.type != field.type:
            raise SchemaError(name, field.name, f"type {actual.type}, expected {field.type}")
        if not field.nullable and table.column(index).null_count:
            raise SchemaError(name, field.name, f"{table.column(index).null_count} null value(s) in a non-nullable column")
        if pa.types.is_fixed_size_list(field.type):
            _check_no_null_children(name, field.name, table.column(index))
    for actual in table.schema:
        if schema.get_field_index(actual.name) < 0:
            raise SchemaError(name, actual.name, "not in the schema")

    if check_metadata:
        version = (table.schema.metadata or {}).get(SCHEMA_VERSION_KEY)
        if version is None:
            raise SchemaError(name, None, "no schema_version")
        if major(version.decode()) != major(SCHEMA_VERSION):
            raise SchemaError(name, None, f"schema_version {version.decode()}, this code reads {SCHEMA_VERSION}")
    return table


def grasps_width(schema: pa.Schema) -> int | None:
    """The joint count of a ``grasps`` table (from its ``squeezed_qpos`` width), or None when it has none."""
    index = schema.get_field_index("squeezed_qpos")
    if index < 0 or not pa.types.is_fixed_size_list(schema.field(index).type):
        return None
    return schema.field(index).type.list_size


def grasps_schema_of(schema: pa.Schema) -> pa.Schema:
    """The ``grasps`` schema of the width a table (or Parquet file) has: the ShadowHand's when it has none."""
    width = grasps_width(schema)
    return grasps_schema(width) if width else GRASPS


def _check_no_null_children(table: str, column: str, values: pa.ChunkedArray) -> None:
    for chunk in values.chunks:
        child = chunk.flatten()
        while pa.types.is_fixed_size_list(child.type):
            if child.null_count:
                raise SchemaError(table, column, "null inside a fixed-size list")
            child = child.flatten()
        if child.null_count:
            raise SchemaError(table, column, "null inside a fixed-size list")


def empty(name: str) -> pa.Table:
    """An empty table of the named schema (metadata included)."""
    return TABLES[name].empty_table()
