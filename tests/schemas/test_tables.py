import io

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas import GRASPS, SCHEMA_VERSION, TABLES, SchemaError, validate
from schemas.version import SCHEMA_VERSION_KEY
from tests.factories import grasps_table

REQUIRED_GRASP_COLUMNS = {
    "grasp_id": "string", "object_id": "string", "object_name": "string", "scale": "float", "round": "int32",
    "shard": "int32", "generator": "string", "seed": "int64", "hand_pose": "fixed_size_list<item: float>[31]",
    "contact_anchors": "fixed_size_list<item: float>[15]", "disc_score": "float", "backend": "string",
    "protocol": "string", "protocol_params": "string", "squeezed_qpos": "fixed_size_list<item: float>[22]",
    "dir_contact": "fixed_size_list<item: bool>[6]", "dir_held": "fixed_size_list<item: bool>[6]",
    "dir_displacement_m": "fixed_size_list<item: float>[6]", "dir_rotation_deg": "fixed_size_list<item: float>[6]",
    "max_penetration_m": "float", "pen_sum_m": "float", "success": "bool", "success_all6": "bool",
    "sim_time_s": "float", "status": "string",
}


def test_grasps_schema_has_the_contract_columns_with_their_types():
    for name, type_text in REQUIRED_GRASP_COLUMNS.items():
        assert str(GRASPS.field(name).type) == type_text, name
    assert GRASPS.field("contact_anchors").nullable and GRASPS.field("disc_score").nullable


def test_every_schema_records_its_name_and_version():
    for name, schema in TABLES.items():
        assert schema.metadata[b"ugg.table"] == name.encode()
        assert schema.metadata[SCHEMA_VERSION_KEY] == SCHEMA_VERSION.encode()


def test_valid_table_survives_a_parquet_round_trip_and_validates_from_its_own_metadata():
    table = grasps_table(6)
    sink = io.BytesIO()
    pq.write_table(table, sink)
    back = pq.read_table(io.BytesIO(sink.getvalue()))
    assert validate(back) is back
    assert back.equals(table)


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(sorted(REQUIRED_GRASP_COLUMNS)))
def test_missing_column_is_named(column):
    table = grasps_table()
    broken = table.drop_columns([column])
    with pytest.raises(SchemaError, match=f"'{column}': missing"):
        validate(broken, "grasps")


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(["scale", "round", "seed", "hand_pose", "dir_held", "success"]))
def test_wrong_type_is_named(column):
    table = grasps_table()
    index = table.schema.get_field_index(column)
    wrong = pa.array(["x"] * table.num_rows)
    broken = table.set_column(index, pa.field(column, pa.string()), wrong)
    with pytest.raises(SchemaError, match=f"'{column}': type string"):
        validate(broken, "grasps")


def test_wrong_fixed_list_width_is_refused():
    table = grasps_table()
    index = table.schema.get_field_index("hand_pose")
    narrow = pa.FixedSizeListArray.from_arrays(pa.array(np.zeros(table.num_rows * 30, np.float32)), 30)
    broken = table.set_column(index, pa.field("hand_pose", narrow.type), narrow)
    with pytest.raises(SchemaError, match="'hand_pose'"):
        validate(broken, "grasps")


def test_null_in_a_required_column_is_refused_but_allowed_where_nullable():
    table = grasps_table()
    index = table.schema.get_field_index("success")
    nulls = pa.array([None] * table.num_rows, pa.bool_())
    with pytest.raises(SchemaError, match=r"'success': .*null"):
        validate(table.set_column(index, GRASPS.field("success"), nulls), "grasps")
    assert table.column("contact_anchors").null_count > 0
    validate(table, "grasps")


def test_extra_column_and_foreign_major_version_are_refused():
    table = grasps_table()
    with pytest.raises(SchemaError, match="'typo_column': not in the schema"):
        validate(table.append_column("typo_column", pa.array([1] * table.num_rows)), "grasps")
    future = table.replace_schema_metadata({**table.schema.metadata, SCHEMA_VERSION_KEY: b"2.0"})
    with pytest.raises(SchemaError, match=r"schema_version 2.0"):
        validate(future, "grasps")
    with pytest.raises(SchemaError, match="no ugg table name"):
        validate(table.replace_schema_metadata({}))


def test_grasps_pose_columns_follow_the_hand_and_name_it():
    from schemas import grasps_schema
    from schemas.tables import SHADOW_JOINTS
    from ugg.hand.registry import get_hand

    assert SHADOW_JOINTS == get_hand("shadow").n_joints and GRASPS is grasps_schema(SHADOW_JOINTS)
    leap = grasps_table(3, hand="leap")
    assert str(leap.schema.field("hand_pose").type) == "fixed_size_list<item: float>[25]"
    assert str(leap.schema.field("squeezed_qpos").type) == "fixed_size_list<item: float>[16]"
    assert leap.column("hand").to_pylist() == ["leap"] * 3
    # validate reads the width off the table, from its own metadata as from the table name.
    assert validate(leap, "grasps") is leap and validate(leap) is leap
    mixed = leap.set_column(leap.schema.get_field_index("squeezed_qpos"), grasps_table(3).schema.field("squeezed_qpos"),
                            grasps_table(3).column("squeezed_qpos"))
    with pytest.raises(SchemaError, match="hand_pose"):
        validate(mixed, "grasps")


def test_a_shard_of_schema_1_0_still_reads_its_hand_columns_as_null(tmp_path):
    """Schema 1.1 added the hand columns (a minor bump): a 1.0 shard, without them, reads through the
    dataset reader with both null, which stands for the ShadowHand."""
    import pyarrow.dataset as pads

    assert SCHEMA_VERSION == "1.1"
    old = grasps_table(2).drop_columns(["hand", "hand_digest"])
    old = old.replace_schema_metadata({**GRASPS.metadata, SCHEMA_VERSION_KEY: b"1.0"})
    pq.write_table(old, tmp_path / "old.parquet")
    read = pads.dataset([str(tmp_path / "old.parquet")], schema=GRASPS, format="parquet").to_table()
    assert read.column("hand").to_pylist() == [None, None] and read.column("hand_pose").equals(old.column("hand_pose"))
