"""The storage layer's location helpers, local and on a real S3 API server (moto on loopback)."""

from __future__ import annotations

import json

import pytest

from tests.conftest import run_cli
from workers.storage import LocalMirror, Root, fetch_folder, join_uri, public_uri, split_location


def test_public_uri_drops_user_info_and_secret_query_keys_and_keeps_the_rest():
    assert public_uri("s3://KEY:SECRET@bucket/x?endpoint_override=h:9000&scheme=http") == \
        "s3://bucket/x?endpoint_override=h:9000&scheme=http"
    assert public_uri("s3://bucket/x?secret_key=S&access_key=A&region=eu-west-1") == "s3://bucket/x?region=eu-west-1"
    assert public_uri("/local/path") == "/local/path"


def test_join_and_split_keep_the_query_on_the_folder():
    uri = "s3://b/r?endpoint_override=127.0.0.1:1&scheme=http"
    assert join_uri(uri, "checkpoints/disc/x") == "s3://b/r/checkpoints/disc/x?endpoint_override=127.0.0.1:1&scheme=http"
    assert split_location(join_uri(uri, "reports/a.html")) == (join_uri(uri, "reports"), "a.html")


def test_uri_of_opens_the_same_file_as_the_root(s3, tmp_path):
    for root in (Root.open(s3.uri(s3.new_bucket(), "r")), Root.open(tmp_path / "r")):
        root.write_bytes_atomic("a/b/c.txt", b"x")
        folder = Root.open(root.uri_of("a/b"))
        assert folder.read_bytes("c.txt") == b"x" and root.walk("a") == ["a/b/c.txt"]


def test_upload_tree_puts_config_json_last_and_deletes_what_the_local_folder_dropped(s3, tmp_path):
    bucket = s3.new_bucket()
    root = Root.open(s3.uri(bucket, "r"))
    local = tmp_path / "ckpt"
    for name in ("train-state/epoch-0001/model.safetensors", "train-state/epoch-0001/config.json",
                 "model.safetensors", "config.json", "metrics.json"):
        (local / name).parent.mkdir(parents=True, exist_ok=True)
        (local / name).write_text(name)
    order = []
    original = Root.write_bytes_atomic
    Root.write_bytes_atomic = lambda self, relative, data: (order.append(relative), original(self, relative, data))[1]
    try:
        known = root.upload_tree(local, "c")
        again = root.upload_tree(local, "c", known=known)
    finally:
        Root.write_bytes_atomic = original
    assert again == known and len(order) == 5  # nothing sent twice
    assert order.index("c/train-state/epoch-0001/config.json") > order.index("c/train-state/epoch-0001/model.safetensors")
    assert order.index("c/config.json") == 4 and order.index("c/train-state/epoch-0001/config.json") < order.index("c/model.safetensors")
    (local / "train-state/epoch-0001/model.safetensors").unlink()
    root.upload_tree(local, "c", known=known)
    assert "r/c/train-state/epoch-0001/model.safetensors" not in s3.keys(bucket)


def test_a_local_mirror_of_a_store_folder_downloads_syncs_and_cleans_up(s3):
    bucket = s3.new_bucket()
    root = Root.open(s3.uri(bucket, "r"))
    root.write_bytes_atomic("out/state.json", b"{}")
    mirror = LocalMirror(root.uri_of("out"))
    assert mirror.remote and (mirror.path / "state.json").read_bytes() == b"{}"
    (mirror.path / "new.json").write_text("1")
    mirror.close()
    assert root.read_bytes("out/new.json") == b"1" and not mirror.path.exists()


def test_fetch_folder_caches_by_content(s3):
    root = Root.open(s3.uri(s3.new_bucket(), "r"))
    root.write_bytes_atomic("d/config.json", b'{"a": 1}')
    first = fetch_folder(root.uri_of("d"), names=("config.json",))
    root.write_bytes_atomic("d/config.json", b'{"a": 2}')
    second = fetch_folder(root.uri_of("d"), names=("config.json",))
    assert first != second and json.loads((second / "config.json").read_text()) == {"a": 2}


@pytest.mark.parametrize("option", ["--generator", "--disc"])
def test_a_checkpoint_uri_with_credentials_is_refused_where_a_manifest_would_record_it(option, tmp_path):
    uri = "s3://KEY:SECRET@bucket/ckpt?endpoint_override=127.0.0.1:1&scheme=http"
    value = f"ugg:{uri}" if option == "--generator" else uri
    refused = run_cli("label", "--root", str(tmp_path / "r"), "--objects", "builtin:1", option, value, check=False,
                      timeout=120)
    assert refused.returncode == 2 and "credentials" in refused.stderr and "SECRET" not in refused.stderr, refused.stderr
    assert not (tmp_path / "r").exists()
