"""Checks of the command line's inputs, run before a command starts Ray or writes anything.

Each check raises ``click.BadParameter`` naming the argument as the user wrote
it (``SOURCE``, ``--objects``, ``--root``), so ``pipeline.cli.main`` prints one
``error: ...`` line and exits 2. They import nothing heavy (no torch, Ray,
simulator), so a bad input fails in well under a second.
"""

from __future__ import annotations

import os
from pathlib import Path

import click

#: URI schemes ``pyarrow.fs.FileSystem.from_uri`` understands.
FILESYSTEM_SCHEMES = ("file", "local", "s3", "gs", "gcs", "hdfs", "viewfs", "abfs", "abfss")


def bad(param_hint: str, message: str) -> click.BadParameter:
    # Quoted like click's own hints ("Invalid value for '--shards'"), so every command reads alike.
    return click.BadParameter(message, param_hint=f"'{param_hint}'")


def check_root(root: str, *, must_exist: bool, param_hint: str = "--root") -> None:
    """A dataset root a command may use: for one that reads (``must_exist``), an existing folder; for
    one that writes, a folder or a path that can be created (its nearest existing parent a writable
    folder). Only the form of a URI is checked here (no network)."""
    if "://" in root:
        scheme = root.split("://", 1)[0].lower()
        if scheme not in FILESYSTEM_SCHEMES:
            raise bad(param_hint, f"{root!r}: unknown filesystem {scheme!r}; known: {', '.join(FILESYSTEM_SCHEMES)}")
        if scheme not in ("file", "local"):
            return
        root = root.split("://", 1)[1]
    path = Path(root).expanduser()
    if path.exists():
        if not path.is_dir():
            raise bad(param_hint, f"{root!r} is not a folder")
        if not must_exist and not os.access(path, os.W_OK | os.X_OK):
            raise bad(param_hint, f"{root!r}: no permission to write in this folder")
        return
    if must_exist:
        raise bad(param_hint, f"{root!r}: no such folder")
    parent = path.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise bad(param_hint, f"{root!r} cannot be created: {str(parent)!r} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise bad(param_hint, f"{root!r} cannot be created: no permission to write in {str(parent)!r}")


def check_objects(spec: str, param_hint: str) -> None:
    """The object source resolves to at least one mesh (``ugg.objects.sources.resolve_objects``)."""
    from ugg.objects.sources import resolve_objects

    try:
        resolve_objects(spec)
    except ValueError as exc:
        raise bad(param_hint, str(exc)) from None


def refuse_recorded_credentials(text: str, param_hint: str) -> None:
    """A spec that rounds record as given (``--generator ugg:URI``, ``--disc URI``) carries no credential in a
    URI (``KEY:SECRET@``, ``secret_key=``): it would be written into the round manifest."""
    import re

    from workers.storage import public_uri

    for uri in re.findall(r"[A-Za-z][A-Za-z0-9+.-]*://[^\s,]+", text):
        if public_uri(uri) != uri and ("@" in uri.split("://", 1)[1].split("/", 1)[0] or "key" in uri.lower()
                                       or "token" in uri.lower()):
            raise bad(param_hint, "a checkpoint URI here is recorded in the round manifest, so it may not carry "
                                  "credentials: give them through the environment (AWS_ACCESS_KEY_ID, ...)")


def check_generator(spec: str, param_hint: str = "--generator", *, hand: str = "shadow") -> None:
    """The generator spec parses and gives grasps of ``hand`` (checked without building the generator
    where a cheaper check exists: no torch)."""
    from ugg.generators import check_generator as check_spec

    refuse_recorded_credentials(spec, param_hint)
    try:
        check_spec(spec, hand)
    except (ValueError, FileNotFoundError) as exc:
        raise bad(param_hint, str(exc)) from None


def check_backend(name: str, param_hint: str = "--backend") -> str:
    """The versioned id of a trial backend name (``sapien`` → its current id, ``sapien-gravity-v2``)."""
    from workers.trials.registry import resolve_backend

    try:
        return resolve_backend(name)
    except KeyError as exc:
        raise bad(param_hint, str(exc.args[0])) from None


def check_protocol(backend: str, protocol: str | None, param_hint: str = "--protocol") -> None:
    """The trial protocol id is one the backend runs."""
    from workers.trials.registry import protocol_json_for

    try:
        protocol_json_for(backend, protocol)
    except ValueError as exc:
        raise bad(param_hint, str(exc)) from None
