"""Dataset root access through pyarrow filesystems, with atomic writes.

A root is a local path or any pyarrow filesystem URI (``s3://bucket/x``,
``gs://...``, ``file:///...``). Workers never assume a shared local disk: every
read and write goes through the ``Root`` they were given.
"""

from __future__ import annotations

import hashlib
import os
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import pyarrow.fs as pafs

from ugg.files import atomic_write_bytes

if TYPE_CHECKING:
    import pyarrow as pa


@dataclass(frozen=True)
class Root:
    """A dataset root: a pyarrow filesystem plus the base path inside it."""

    uri: str
    fs: pafs.FileSystem
    base: str

    @classmethod
    def open(cls, uri: str | os.PathLike[str]) -> Root:
        """The root at ``uri``; creates nothing (folders appear with the first file written
        into them, so a command that fails early leaves no empty root behind).

        ``NotADirectoryError`` when a local ``uri`` names an existing file.
        """
        text = os.fspath(uri)
        if "://" not in text:
            local = Path(text).expanduser().resolve()
            if local.exists() and not local.is_dir():
                raise NotADirectoryError(f"{text} is not a folder")
            return cls(uri=str(local), fs=pafs.LocalFileSystem(), base=str(local))
        fs, base = pafs.FileSystem.from_uri(text)
        return cls(uri=text, fs=fs, base=base.rstrip("/"))

    def path(self, relative: str) -> str:
        """Absolute path inside the filesystem of a root-relative path."""
        return f"{self.base}/{relative.lstrip('/')}"

    def exists(self, relative: str) -> bool:
        return self.fs.get_file_info(self.path(relative)).type != pafs.FileType.NotFound

    def read_bytes(self, relative: str) -> bytes:
        with self.fs.open_input_stream(self.path(relative)) as stream:
            return stream.read()

    def write_bytes_atomic(self, relative: str, data: bytes) -> None:
        """Write ``data`` under a temporary name in the same folder, then rename.

        A reader never sees a half-written file; a crash leaves at most a
        ``.tmp-*`` file that the next writer of the same name ignores. A local root is written by
        :func:`ugg.files.atomic_write_bytes` (fsynced), the one writer of local files.
        """
        final = self.path(relative)
        folder = final.rsplit("/", 1)[0]
        self.fs.create_dir(folder, recursive=True)
        if self.is_local:
            atomic_write_bytes(final, data)
            return
        tmp = f"{folder}/.tmp-{uuid.uuid4().hex}-{final.rsplit('/', 1)[1]}"
        with self.fs.open_output_stream(tmp) as out:
            out.write(data)
        self.fs.move(tmp, final)

    def sha256(self, relative: str) -> str:
        """Hex sha256 of a file of the root, streamed (``hashlib.file_digest``)."""
        with self.fs.open_input_stream(self.path(relative)) as stream:
            return hashlib.file_digest(stream, "sha256").hexdigest()

    @property
    def is_local(self) -> bool:
        return isinstance(self.fs, pafs.LocalFileSystem)

    def create_exclusive(self, relative: str, data: bytes) -> bool:
        """Create a file only if no file has that name; ``False`` if one exists.

        On a local root this is atomic and all-or-nothing: the bytes go to a
        temporary file that is hard-linked to the name (``link`` fails if the
        name exists), so a kill never leaves a half-written file under the
        name. pyarrow exposes no conditional write for object stores, so there
        it is check-then-write, and a caller that needs certainty reads the
        file back.
        """
        final = self.path(relative)
        folder = final.rsplit("/", 1)[0]
        self.fs.create_dir(folder, recursive=True)
        if self.is_local:
            tmp = f"{folder}/.tmp-{uuid.uuid4().hex}-{final.rsplit('/', 1)[1]}"
            with open(tmp, "wb") as out:
                out.write(data)
            try:
                os.link(tmp, final)
            except FileExistsError:
                return False
            finally:
                os.unlink(tmp)
            return True
        if self.exists(relative):
            return False
        self.write_bytes_atomic(relative, data)
        return True

    def list(self, relative_dir: str, suffix: str = "") -> list[str]:
        """Root-relative paths of the files directly in a folder, sorted."""
        selector = pafs.FileSelector(self.path(relative_dir), allow_not_found=True)
        names = []
        for info in self.fs.get_file_info(selector):
            name = info.base_name
            if info.type == pafs.FileType.File and not name.startswith(".tmp-") and name.endswith(suffix):
                names.append(f"{relative_dir.rstrip('/')}/{name}")
        return sorted(names)

    def list_dirs(self, relative_dir: str) -> list[str]:
        """Root-relative paths of the folders directly in a folder, sorted."""
        selector = pafs.FileSelector(self.path(relative_dir), allow_not_found=True)
        return sorted(
            f"{relative_dir.rstrip('/')}/{info.base_name}"
            for info in self.fs.get_file_info(selector)
            if info.type == pafs.FileType.Directory
        )

    def delete(self, relative: str) -> None:
        if self.exists(relative):
            self.fs.delete_file(self.path(relative))

    def write_table_atomic(self, relative: str, table: pa.Table) -> bytes:
        """Write a Parquet file atomically; returns its bytes (for checksums).

        Options are fixed so that the same table gives the same bytes.
        """
        data = parquet_bytes(table)
        self.write_bytes_atomic(relative, data)
        return data

    def read_table(self, relative: str) -> pa.Table:
        import pyarrow.parquet as pq

        with self.fs.open_input_file(self.path(relative)) as handle:
            return pq.read_table(handle)


def parquet_bytes(table: pa.Table) -> bytes:
    """Serialise a table to Parquet deterministically (no timestamps, fixed options)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd", use_dictionary=True, write_statistics=True)
    return sink.getvalue().to_pybytes()
