"""Model checkpoints: a folder with ``model.safetensors`` (weights only) and ``config.json``.

DESIGN §7: nothing pickled, and loading refuses a file whose hash or config
does not match. ``config.json`` holds::

    {"schema_version": 1, "kind": "...", "config": {...}, "metrics": {...},
     "data_digests": {...}, "weights_sha256": "<sha256 of model.safetensors>", ...}

The core functions work on bytes (:func:`checkpoint_files`,
:func:`load_checkpoint_files`) so callers can keep checkpoints in any storage
(the pipeline reads them through pyarrow filesystems);
:func:`save_checkpoint` / :func:`load_checkpoint` are the local-folder
conveniences. Weights files are checked before the safetensors parser sees
them: a pickle or zip (``torch.save``) file, a truncated file or one whose
hash differs from the config is refused with a :class:`CheckpointError` whose
message is one line naming the file and the reason; no byte of a refused file
is ever executed, since nothing here can unpickle.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load as _safetensors_load
from safetensors.torch import save as _safetensors_save

from ugg.errors import BadInput
from ugg.files import atomic_write_bytes  # re-exported: the checkpoint writers import it from here

#: Version of the config.json layout; a loader refuses any other.
CHECKPOINT_SCHEMA_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
#: Fields every config.json has; ``checkpoint_files`` fills the last four.
REQUIRED_FIELDS = ("kind", "config", "metrics", "data_digests", "schema_version", "weights_sha256")

# A safetensors header is JSON; anything past this is not a header we wrote.
_MAX_HEADER_BYTES = 100_000_000


class CheckpointError(BadInput):
    """A checkpoint that cannot be trusted or used; the message is one line naming the file and why."""

    def __init__(self, source: str, reason: str) -> None:
        message = f"checkpoint {source}: {reason}".replace("\n", " ")
        super().__init__(message)
        self.source = source
        self.reason = reason


def sha256_hex(data: bytes) -> str:
    """Hex sha256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def canonical_json(value: Any) -> bytes:
    """Sorted, indented, strict JSON (no NaN or infinity) ending in a newline: the same dict gives the same bytes."""
    return (json.dumps(value, sort_keys=True, indent=2, allow_nan=False) + "\n").encode()


def safetensors_bytes(tensors: dict[str, torch.Tensor]) -> bytes:
    """Tensors as safetensors bytes; copies make views and shared storage safe to write."""
    return _safetensors_save({name: tensor.detach().cpu().contiguous().clone() for name, tensor in tensors.items()})


def load_safetensors_bytes(data: bytes, source: str) -> dict[str, torch.Tensor]:
    """Parse safetensors ``data`` after checking it is one, complete; :class:`CheckpointError` otherwise."""
    _check_safetensors_layout(data, source)
    try:
        return _safetensors_load(data)
    except Exception as error:  # the parser's own errors, reworded as ours
        raise CheckpointError(source, f"unreadable safetensors ({type(error).__name__}: {error})") from None


def checkpoint_files(tensors: dict[str, torch.Tensor], config: dict[str, Any]) -> dict[str, bytes]:
    """The two files of a checkpoint, ``{"model.safetensors": bytes, "config.json": bytes}``.

    ``config`` must name its ``kind`` (str) and carry the model's ``config``
    (a JSON-able dict); ``metrics`` and ``data_digests`` default to empty, and
    any further JSON-able keys are kept. ``schema_version`` and
    ``weights_sha256`` are filled in here.
    """
    if not isinstance(config.get("kind"), str) or not config["kind"]:
        raise BadInput("a checkpoint config needs a non-empty 'kind'")
    if not isinstance(config.get("config"), dict):
        raise BadInput("a checkpoint config needs the model's 'config' as a dict")
    weights = safetensors_bytes(tensors)
    document = {"metrics": {}, "data_digests": {}, **config}
    document["schema_version"] = CHECKPOINT_SCHEMA_VERSION
    document["weights_sha256"] = sha256_hex(weights)
    return {WEIGHTS_FILE: weights, CONFIG_FILE: canonical_json(document)}


def parse_checkpoint_config(config: bytes, source: str, expected_kind: str) -> dict[str, Any]:
    """The checked ``config.json`` document: JSON object, every required field, this schema and kind."""
    where = f"{source}/{CONFIG_FILE}"
    try:
        document = json.loads(config.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise CheckpointError(where, f"not JSON ({error})") from None
    if not isinstance(document, dict):
        raise CheckpointError(where, f"expected a JSON object, got {type(document).__name__}")
    missing = [field for field in REQUIRED_FIELDS if field not in document]
    if missing:
        raise CheckpointError(where, f"missing field(s) {', '.join(missing)}")
    if document["schema_version"] != CHECKPOINT_SCHEMA_VERSION:
        raise CheckpointError(
            where, f"schema_version {document['schema_version']!r}, this code reads {CHECKPOINT_SCHEMA_VERSION}"
        )
    if document["kind"] != expected_kind:
        raise CheckpointError(where, f"kind {document['kind']!r}, expected {expected_kind!r}")
    if not isinstance(document["config"], dict):
        raise CheckpointError(where, "field config is not an object")
    return document


def load_checkpoint_files(
    weights: bytes, config: bytes, source: str, expected_kind: str
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """``(tensors, config document)`` of a checkpoint given its two files' bytes.

    ``source`` names the checkpoint in error messages (a folder or URI). The
    config is checked first, then the weights' layout (safetensors, complete),
    then their hash against ``weights_sha256``; only then are they parsed.
    """
    document = parse_checkpoint_config(config, source, expected_kind)
    weights_source = f"{source}/{WEIGHTS_FILE}"
    _check_safetensors_layout(weights, weights_source)
    actual = sha256_hex(weights)
    if actual != document["weights_sha256"]:
        raise CheckpointError(
            weights_source,
            f"sha256 {actual[:16]}… does not match config.json's {str(document['weights_sha256'])[:16]}…",
        )
    return load_safetensors_bytes(weights, weights_source), document


def save_checkpoint(
    directory: str | os.PathLike, tensors: dict[str, torch.Tensor], config: dict[str, Any]
) -> dict[str, Any]:
    """Write a checkpoint folder atomically per file; returns the config document written.

    Each file goes to a temporary name and is renamed into place, weights
    first: a kill between the two renames leaves new weights beside the old
    config, which the hash check then refuses rather than loading a mix.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    files = checkpoint_files(tensors, config)
    for name in (WEIGHTS_FILE, CONFIG_FILE):
        atomic_write_bytes(directory / name, files[name])
    return json.loads(files[CONFIG_FILE])


def load_checkpoint(directory: str | os.PathLike, kind: str) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Read and check a checkpoint folder, local or a pyarrow filesystem URI (``s3://bucket/x?endpoint_override=…``,
    read into memory, never through the working directory); see :func:`load_checkpoint_files`."""
    if "://" in os.fspath(directory):
        return _load_remote_checkpoint(os.fspath(directory), kind)
    directory = Path(directory)
    contents = {}
    for name in (WEIGHTS_FILE, CONFIG_FILE):
        try:
            contents[name] = (directory / name).read_bytes()
        except FileNotFoundError:
            raise CheckpointError(str(directory), f"no {name}") from None
        except IsADirectoryError:
            raise CheckpointError(str(directory), f"{name} is a directory") from None
    return load_checkpoint_files(contents[WEIGHTS_FILE], contents[CONFIG_FILE], str(directory), kind)


def _load_remote_checkpoint(uri: str, kind: str) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    import urllib.parse

    import pyarrow.fs as pafs

    # Messages name the folder without its query (endpoint options) or user info (credentials).
    parts = urllib.parse.urlsplit(uri)
    source = f"{parts.scheme}://{parts.netloc.rpartition('@')[2]}{parts.path}"
    try:
        fs, base = pafs.FileSystem.from_uri(uri)
    except (OSError, ValueError) as error:
        raise CheckpointError(source, f"cannot open its filesystem ({str(error).splitlines()[0]})") from None
    contents = {}
    for name in (WEIGHTS_FILE, CONFIG_FILE):
        try:
            with fs.open_input_stream(f"{base.rstrip('/')}/{name}") as stream:
                contents[name] = stream.read()
        except FileNotFoundError:
            raise CheckpointError(source, f"no {name}") from None
    return load_checkpoint_files(contents[WEIGHTS_FILE], contents[CONFIG_FILE], source, kind)


def _check_safetensors_layout(data: bytes, source: str) -> None:
    """Refuse anything but a complete safetensors file, naming what it looks like instead."""
    # A safetensors header length can have 0x80 or "PK" as its low bytes; only a file
    # without the header's opening brace at byte 8 is named for what it looks like.
    if (data[:1] == b"\x80" or data[:2] == b"PK") and data[8:9] != b"{":
        looks_like = "a pickle" if data[:1] == b"\x80" else "a zip archive (torch.save)"
        raise CheckpointError(source, f"not a safetensors file (looks like {looks_like}); refusing to load it")
    if len(data) < 8:
        raise CheckpointError(source, f"truncated: {len(data)} bytes, not even a safetensors header length")
    (header_length,) = struct.unpack("<Q", data[:8])
    if header_length > _MAX_HEADER_BYTES or data[8:9] != b"{":
        raise CheckpointError(source, "not a safetensors file (no JSON header after the length)")
    if 8 + header_length > len(data):
        raise CheckpointError(source, f"truncated: header of {header_length} bytes, file has {len(data)} bytes")
    try:
        header = json.loads(data[8 : 8 + header_length])
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise CheckpointError(source, "not a safetensors file (header is not JSON)") from None
    if not isinstance(header, dict):
        raise CheckpointError(source, "not a safetensors file (header is not a JSON object)")
    ends = [
        entry["data_offsets"][1]
        for name, entry in header.items()
        if name != "__metadata__" and isinstance(entry, dict) and "data_offsets" in entry
    ]
    data_length = len(data) - 8 - header_length
    needed = max(ends, default=0)
    if needed > data_length:
        raise CheckpointError(source, f"truncated: tensors need {needed} data bytes, file has {data_length}")
