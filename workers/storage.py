"""Dataset root access through pyarrow filesystems, with atomic writes: the one storage layer under ROOT.

A root is a local path or any pyarrow filesystem URI (``s3://bucket/x``,
``gs://...``, ``file:///...``). Workers never assume a shared local disk: every
read and write goes through the ``Root`` they were given. Everything under ROOT
(catalogue, caches, rounds, errors, checkpoints, loops, evals, reports,
versions, leases, MCAP) is written here, by pyarrow's filesystem layer: it
has every call the pipeline needs (streams, listings, deletes) for local
disks, S3 and GCS alike, and it is a dependency already. The one call pyarrow
lacks is a conditional write (S3's ``If-None-Match`` / ``If-Match``); for
leases on ``s3://`` roots :func:`_s3_client` uses boto3 when it is installed
(see :meth:`Root.create_exclusive`).

Credentials are never part of what is written: pyarrow and boto3 read them from
the environment (``AWS_ACCESS_KEY_ID`` …, ``~/.aws``, instance roles), and a URI
that carries some (``s3://KEY:SECRET@bucket/x``, ``?secret_key=``) is recorded
as :func:`public_uri`, with them left out.

Tools that need a local folder (torch checkpoints, CoACD, MCAP writers) work in
a temporary folder and hand the result over whole: :meth:`Root.upload_tree`
puts a folder's files in place one by one, ``config.json`` last in each folder
(a reader that finds a checkpoint's config finds its weights), and
:class:`LocalMirror` keeps a local working copy of a root folder in step.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import urllib.parse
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
        """Absolute path inside the filesystem of a root-relative path (a local path only on a local root:
        use :meth:`uri_of` for a location another command or node opens)."""
        return f"{self.base}/{relative.lstrip('/')}"

    def uri_of(self, relative: str) -> str:
        """The location of a root-relative path as ``Root.open`` and every command take it: a local path on a
        local root, else this root's URI with the path appended (its query, e.g. ``endpoint_override``, kept)."""
        relative = relative.strip("/")
        if self.is_local:
            return str(Path(self.base) / relative) if relative else self.base
        return join_uri(self.uri, relative)

    @property
    def public_uri(self) -> str:
        """The root's URI without credentials, the form any manifest, config or report records."""
        return public_uri(self.uri)

    def exists(self, relative: str) -> bool:
        return self.fs.get_file_info(self.path(relative)).type != pafs.FileType.NotFound

    def read_bytes(self, relative: str) -> bytes:
        """The bytes of a root file (``FileNotFoundError`` when there is none). On ``s3://`` with boto3 one
        ``GetObject``; pyarrow's stream asks for the object's size first (a ``HeadObject`` more)."""
        client = self._s3()
        if client is not None:
            tagged = client.get_tagged(self.path(relative))
            if tagged is None:
                raise FileNotFoundError(self.path(relative))
            return tagged[0]
        with self.fs.open_input_stream(self.path(relative)) as stream:
            return stream.read()

    def write_bytes_atomic(self, relative: str, data: bytes) -> None:
        """Write ``data`` so that a reader sees the old file or the new one, never a part.

        A local root is written by :func:`ugg.files.atomic_write_bytes` (a temporary name in the same
        folder, fsynced, renamed), the one writer of local files; a crash leaves at most a temporary file
        that readers ignore. An object store's PUT (a multipart upload for a large file) is already
        all-or-nothing: the object appears whole when the stream closes, and a writer killed before that
        leaves nothing under the name. There a temporary object and a "rename" (a copy and a delete,
        three requests and the bytes twice) would add cost and no safety, so the bytes go to the name.
        """
        final = self.path(relative)
        folder = final.rsplit("/", 1)[0]
        if self.is_local:
            self.fs.create_dir(folder, recursive=True)
            atomic_write_bytes(final, data)
            return
        client = self._s3()
        if client is not None and len(data) <= _SINGLE_PUT_BYTES:
            # pyarrow 26's S3 output stream is a multipart upload for any size (create, part, complete:
            # three requests); one PutObject is one.
            client.put(final, data)
            return
        with self.fs.open_output_stream(final) as out:
            out.write(data)

    def open_input_file(self, relative: str):
        """A random-access reader of a root file (Parquet footers, safetensors headers)."""
        return self.fs.open_input_file(self.path(relative))

    def size(self, relative: str) -> int | None:
        """Bytes of a root file; ``None`` when there is none."""
        info = self.fs.get_file_info(self.path(relative))
        return None if info.type == pafs.FileType.NotFound else info.size

    def walk(self, relative_dir: str) -> list[str]:
        """Root-relative paths of every file under a folder, recursively, sorted (temporary files left out)."""
        prefix = self.path(relative_dir).rstrip("/")
        selector = pafs.FileSelector(prefix, recursive=True, allow_not_found=True)
        found = []
        for info in self.fs.get_file_info(selector):
            if info.type != pafs.FileType.File or ".tmp-" in info.path:
                continue
            found.append(f"{relative_dir.strip('/')}/{info.path[len(prefix):].lstrip('/')}".lstrip("/"))
        return sorted(found)

    def remove_tree(self, relative_dir: str) -> None:
        """Delete every file under a folder (no-op when there is none)."""
        if self.is_local:
            shutil.rmtree(self.path(relative_dir), ignore_errors=True)
            return
        for path in self.walk(relative_dir):
            self.fs.delete_file(self.path(path))

    def download_tree(self, relative_dir: str, local_dir: str | os.PathLike) -> list[str]:
        """Copy every file under a root folder into ``local_dir`` (same relative layout); returns the
        paths copied, relative to the folder."""
        copied = []
        prefix = relative_dir.strip("/")
        for path in self.walk(relative_dir):
            inner = path[len(prefix):].lstrip("/")
            atomic_local_write(Path(local_dir) / inner, self.read_bytes(path))
            copied.append(inner)
        return copied

    def upload_tree(self, local_dir: str | os.PathLike, relative_dir: str,
                    known: dict[str, str] | None = None, delete_extra: bool = True) -> dict[str, str]:
        """Put a local folder's files under a root folder; returns ``{inner path: sha256}`` of what is there.

        Files whose sha256 is in ``known`` (a previous call's return) are not sent again. Deeper folders
        first and, within a folder, ``config.json`` last, so a reader that finds a checkpoint's config
        finds the weights it names; then files under the root folder that the local one no longer has
        (e.g. pruned train states) are deleted. A local root is written through the same atomic writer.
        """
        local_dir = Path(local_dir)
        known = dict(known or {})
        files = [p for p in local_dir.rglob("*") if p.is_file() and ".tmp-" not in p.name and not p.name.startswith(".")]

        def order(path: Path):
            inner = path.relative_to(local_dir)
            return (-len(inner.parts), str(inner.parent), path.name == "config.json", path.name)

        present: dict[str, str] = {}
        for path in sorted(files, key=order):
            inner = path.relative_to(local_dir).as_posix()
            data = path.read_bytes()
            digest = hashlib.sha256(data).hexdigest()
            if known.get(inner) != digest:
                self.write_bytes_atomic(f"{relative_dir.strip('/')}/{inner}", data)
            present[inner] = digest
        if delete_extra:
            prefix = relative_dir.strip("/")
            for path in self.walk(relative_dir):
                inner = path[len(prefix):].lstrip("/")
                if inner not in present and not inner.startswith("ray-train/"):
                    self.fs.delete_file(self.path(path))
        return present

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
        name. pyarrow exposes no conditional write for object stores; on an
        ``s3://`` root with boto3 installed this is one ``PutObject`` with
        ``If-None-Match: *``, which S3 (since 2024-08), MinIO and moto refuse
        with ``412 PreconditionFailed`` when the name exists, so exactly one of
        two racing writers wins (:attr:`conditional_writes` is then ``True``).
        Elsewhere it is check-then-write, and a caller that needs certainty
        reads the file back.
        """
        final = self.path(relative)
        folder = final.rsplit("/", 1)[0]
        if self.is_local:
            self.fs.create_dir(folder, recursive=True)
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
        client = self._s3()
        if client is not None:
            return client.put_if(final, data, none_match=True)
        if self.exists(relative):
            return False
        self.write_bytes_atomic(relative, data)
        return True

    @property
    def conditional_writes(self) -> bool:
        """Whether :meth:`create_exclusive` and :meth:`replace_if` are atomic on this root."""
        return self.is_local or self._s3() is not None

    def read_tagged(self, relative: str) -> tuple[bytes, str] | None:
        """``(bytes, tag)`` of a file, the tag changing with every write (the ETag on S3, else the sha256)."""
        client = self._s3()
        if client is not None:
            return client.get_tagged(self.path(relative))
        try:
            data = self.read_bytes(relative)
        except FileNotFoundError:
            return None
        return data, hashlib.sha256(data).hexdigest()

    def replace_if(self, relative: str, data: bytes, tag: str) -> bool:
        """Replace a file only if it is still the one :meth:`read_tagged` gave ``tag`` for; ``False`` if it changed.

        Atomic on S3 with boto3 (``PutObject`` with ``If-Match: <ETag>``) and on a local root (an
        exclusive lock file around compare-and-rename); elsewhere compare-then-write.
        """
        client = self._s3()
        if client is not None:
            return client.put_if(self.path(relative), data, match=tag)
        if self.is_local:
            import fcntl

            final = self.path(relative)
            with open(f"{final.rsplit('/', 1)[0]}/.{final.rsplit('/', 1)[1]}.lock", "a") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)
                current = self.read_tagged(relative)
                if current is None or current[1] != tag:
                    return False
                self.write_bytes_atomic(relative, data)
                return True
        current = self.read_tagged(relative)
        if current is None or current[1] != tag:
            return False
        self.write_bytes_atomic(relative, data)
        return True

    def _s3(self) -> _S3Conditional | None:
        if self.is_local or not self.uri.startswith("s3://"):
            return None
        return _s3_client(self.uri)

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


def is_uri(location: str | os.PathLike) -> bool:
    """Whether ``location`` names a filesystem URI (``s3://…``) rather than a local path."""
    return "://" in os.fspath(location)


def join_uri(uri: str, relative: str) -> str:
    """``uri`` (``scheme://bucket/path?query``) with ``relative`` appended to its path, its query kept."""
    head, mark, query = uri.partition("?")
    joined = f"{head.rstrip('/')}/{relative.strip('/')}" if relative.strip("/") else head
    return f"{joined}{mark}{query}"


#: URI query keys that carry a secret (pyarrow's and the AWS tools' spellings).
_SECRET_KEYS = {"access_key", "secret_key", "session_token", "aws_access_key_id", "aws_secret_access_key",
                "aws_session_token", "access_token", "credential_token", "role_arn", "external_id"}


def public_uri(location: str | os.PathLike) -> str:
    """``location`` as it may be written down: no user info (``KEY:SECRET@``) and no credential query keys."""
    text = os.fspath(location)
    if not is_uri(text):
        return text
    parts = urllib.parse.urlsplit(text)
    netloc = parts.netloc.rpartition("@")[2]
    query = [(k, v) for k, v in urllib.parse.parse_qsl(parts.query, keep_blank_values=True) if k.lower() not in _SECRET_KEYS]
    return urllib.parse.urlunsplit((parts.scheme, netloc, parts.path, urllib.parse.urlencode(query, safe=":/"),
                                    parts.fragment))


def atomic_local_write(path: str | os.PathLike, data: bytes) -> None:
    """A local file written whole (:func:`ugg.files.atomic_write_bytes`), its folder made first."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)


def local_temp_dir(prefix: str) -> Path:
    """A new private folder in the system's temporary folder (never the working directory)."""
    return Path(tempfile.mkdtemp(prefix=f"ugg-{prefix}-"))


class LocalMirror:
    """A local working copy of a folder that lives in a root: ``path`` to work in, ``sync()`` to put it back.

    For a local location the mirror *is* the folder (``sync`` does nothing). For a store URI the
    folder's files are downloaded into a new temporary folder (so a killed run resumes from what it
    last synced), and ``sync`` uploads what changed (:meth:`Root.upload_tree`). ``close`` syncs and
    removes the temporary folder; a run killed by a signal leaves it in the system's temporary folder.
    Picklable, so a Ray Train worker on the same node can sync too.
    """

    def __init__(self, location: str | os.PathLike, prefix: str = "mirror") -> None:
        self.location = os.fspath(location)
        self.remote = is_uri(self.location)
        self._known: dict[str, str] = {}
        if self.remote:
            self.root = Root.open(self.location)
            self.path = local_temp_dir(prefix)
            for inner in self.root.download_tree("", self.path):
                self._known[inner] = hashlib.sha256((self.path / inner).read_bytes()).hexdigest()
        else:
            self.root = None
            self.path = Path(self.location).expanduser()

    def sync(self, *_ignored) -> None:
        if self.remote:
            self._known = self.root.upload_tree(self.path, "", known=self._known)

    def close(self, sync: bool = True) -> None:
        if self.remote:
            if sync:
                self.sync()
            shutil.rmtree(self.path, ignore_errors=True)

    def __enter__(self) -> LocalMirror:
        return self

    def __exit__(self, kind, *_exc) -> None:
        self.close(sync=True)


def fetch_folder(location: str | os.PathLike, names: tuple[str, ...] = ("model.safetensors", "config.json")) -> Path:
    """A local folder with ``names`` of the folder at ``location``: the folder itself when it is local, else a
    copy in a content-addressed cache in the system's temporary folder (keyed by the sha256 of the files'
    bytes, so a changed checkpoint is a new entry, and the loader's own hash check still runs on the copy)."""
    text = os.fspath(location)
    if not is_uri(text):
        return Path(text).expanduser()
    root = Root.open(text)
    contents = {}
    for name in names:
        try:
            contents[name] = root.read_bytes(name)
        except FileNotFoundError:
            continue
    digest = hashlib.sha256(b"".join(hashlib.sha256(contents[n]).digest() for n in sorted(contents))).hexdigest()
    cached = Path(tempfile.gettempdir()) / f"ugg-cache-{os.getuid()}" / "folders" / digest[:32]
    for name, data in contents.items():
        if not (cached / name).is_file():
            atomic_local_write(cached / name, data)
    cached.mkdir(parents=True, exist_ok=True)
    return cached


class _S3Conditional:
    """Single-request PUTs and GETs and conditional PUTs on an S3 API (pyarrow has no conditional write, and
    its output stream is always a multipart upload): boto3 with the root URI's endpoint, scheme and region,
    credentials from the same places pyarrow reads them (environment, ``~/.aws``, instance roles, the URI)."""

    def __init__(self, uri: str) -> None:
        import boto3

        parts = urllib.parse.urlsplit(uri)
        query = dict(urllib.parse.parse_qsl(parts.query))
        endpoint = query.get("endpoint_override") or os.environ.get("AWS_ENDPOINT_URL_S3") or os.environ.get("AWS_ENDPOINT_URL")
        if endpoint and "://" not in endpoint:
            endpoint = f"{query.get('scheme', 'https')}://{endpoint}"
        user, _, secret = parts.netloc.rpartition("@")[0].partition(":")
        options = {"endpoint_url": endpoint or None, "region_name": query.get("region") or None}
        if user:
            options.update(aws_access_key_id=urllib.parse.unquote(user), aws_secret_access_key=urllib.parse.unquote(secret))
        self.client = boto3.session.Session().client("s3", **options)

    @staticmethod
    def _split(path: str) -> tuple[str, str]:
        bucket, _, key = path.partition("/")
        return bucket, key

    def put(self, path: str, data: bytes) -> None:
        bucket, key = self._split(path)
        self.client.put_object(Bucket=bucket, Key=key, Body=data)

    def put_if(self, path: str, data: bytes, *, none_match: bool = False, match: str | None = None) -> bool:
        from botocore.exceptions import ClientError

        bucket, key = self._split(path)
        condition = {"IfNoneMatch": "*"} if none_match else {"IfMatch": match}
        try:
            self.client.put_object(Bucket=bucket, Key=key, Body=data, **condition)
        except ClientError as error:
            code = str(error.response.get("Error", {}).get("Code"))
            status = error.response.get("ResponseMetadata", {}).get("HTTPStatusCode")
            if code in ("PreconditionFailed", "ConditionalRequestConflict", "NoSuchKey", "404") or status in (409, 412):
                return False
            raise
        return True

    def get_tagged(self, path: str) -> tuple[bytes, str] | None:
        from botocore.exceptions import ClientError

        bucket, key = self._split(path)
        try:
            response = self.client.get_object(Bucket=bucket, Key=key)
        except ClientError as error:
            if str(error.response.get("Error", {}).get("Code")) in ("NoSuchKey", "404"):
                return None
            raise
        return response["Body"].read(), response["ETag"]


_S3_CLIENTS: dict[str, _S3Conditional | None] = {}
#: Files up to this size go to S3 as one PutObject (S3's single-PUT limit is 5 GiB; these are held in memory anyway).
_SINGLE_PUT_BYTES = 256 * 1024 * 1024


def _s3_client(uri: str) -> _S3Conditional | None:
    """The conditional-write client of an ``s3://`` URI, one per endpoint; ``None`` without boto3."""
    parts = urllib.parse.urlsplit(uri)
    key = f"{parts.netloc.rpartition('@')[0]}|{parts.query}"
    if key not in _S3_CLIENTS:
        try:
            _S3_CLIENTS[key] = _S3Conditional(uri)
        except ImportError:
            _S3_CLIENTS[key] = None
    return _S3_CLIENTS[key]


def split_location(location: str | os.PathLike) -> tuple[str, str]:
    """``(folder location, file name)`` of a local path or a URI (its query kept on the folder)."""
    text = os.fspath(location)
    if not is_uri(text):
        path = Path(text).expanduser()
        return str(path.parent), path.name
    head, mark, query = text.partition("?")
    folder, _, name = head.rstrip("/").rpartition("/")
    return f"{folder}{mark}{query}", name


def write_location(location: str | os.PathLike, data: bytes) -> None:
    """Write a whole file at a local path or a URI (``Root.write_bytes_atomic`` of its folder)."""
    folder, name = split_location(location)
    Root.open(folder).write_bytes_atomic(name, data)


def read_location(location: str | os.PathLike) -> bytes:
    """The bytes of the file at a local path or a URI."""
    folder, name = split_location(location)
    return Root.open(folder).read_bytes(name)
