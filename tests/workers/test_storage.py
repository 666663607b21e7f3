import pyarrow as pa

from tests.factories import grasps_table
from workers.storage import Root, parquet_bytes


def test_atomic_write_leaves_no_temporary_files_and_lists_only_finished_ones(tmp_path):
    root = Root.open(tmp_path / "r")
    root.write_bytes_atomic("a/x.bin", b"1")
    (tmp_path / "r" / "a" / ".tmp-deadbeef-y.bin").write_bytes(b"half")  # what a crash leaves
    assert root.list("a") == ["a/x.bin"]
    assert root.read_bytes("a/x.bin") == b"1"
    root.write_bytes_atomic("a/x.bin", b"2")
    assert root.read_bytes("a/x.bin") == b"2"


def test_same_table_gives_same_parquet_bytes_and_reads_back(tmp_path):
    table = grasps_table(5)
    assert parquet_bytes(table) == parquet_bytes(grasps_table(5))
    root = Root.open(f"file://{tmp_path}/uri-root")
    root.write_table_atomic("t.parquet", table)
    assert root.read_table("t.parquet").equals(table)
    assert root.list("missing-folder") == []
    root.delete("t.parquet")
    assert not root.exists("t.parquet")


def test_schema_metadata_survives_the_write(tmp_path):
    root = Root.open(tmp_path)
    root.write_table_atomic("g.parquet", grasps_table(2))
    assert root.read_table("g.parquet").schema.metadata[b"ugg.table"] == b"grasps"
    assert isinstance(root.read_table("g.parquet"), pa.Table)


def test_opening_a_root_creates_nothing_until_a_file_is_written(tmp_path):
    root = Root.open(tmp_path / "new" / "root")
    assert not (tmp_path / "new").exists()
    assert root.list("rounds") == [] and not root.exists("objects")
    root.write_bytes_atomic("rounds/x.bin", b"1")
    assert (tmp_path / "new" / "root" / "rounds" / "x.bin").read_bytes() == b"1"


def test_a_root_that_is_a_file_is_refused(tmp_path):
    import pytest

    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(NotADirectoryError, match="is not a folder"):
        Root.open(tmp_path / "file")
