"""Discriminators that rank candidates before simulation (``label --disc DIR|default``).

A scorer is named by a checkpoint folder (a local path or a pyarrow
filesystem URI such as ``s3://bucket/ugg/checkpoints/disc/x``), or ``default``
for the checkpoint shipped with the package (``ugg/checkpoints/disc-default``).
The driver reads only its ``config.json`` to learn the weights hash it
records; each scoring worker loads the weights once, refusing a folder whose
weights no longer match that hash.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from ugg.disc.shipped import SHIPPED_DISCRIMINATOR as DEFAULT_DISC
from ugg.errors import BadInput


@dataclass(frozen=True)
class ScorerIdentity:
    """A discriminator that ranks candidates before simulation, as data: where it is, its weights hash,
    and how many of each (object, scale)'s candidates of a shard to keep (``None``: score, keep all)."""

    spec: str
    weights_sha256: str
    keep: int | None = None

    def as_inputs(self) -> dict:
        return {"disc": self.spec, "weights_sha256": self.weights_sha256, "keep": self.keep}


def disc_location(spec: str) -> str:
    """The checkpoint folder a ``--disc`` spec names (``default``: the shipped one)."""
    if spec == "default":
        if not (DEFAULT_DISC / "config.json").is_file():
            raise BadInput("--disc default: no discriminator is shipped with this version; pass a checkpoint folder")
        return str(DEFAULT_DISC)
    return spec


def _read(location: str, name: str) -> bytes:
    import pyarrow.fs as pafs

    if "://" in location:
        fs, base = pafs.FileSystem.from_uri(location)
    else:
        fs, base = pafs.LocalFileSystem(), str(Path(location).expanduser().resolve())
    path = f"{base.rstrip('/')}/{name}"
    try:
        with fs.open_input_stream(path) as stream:
            return stream.read()
    except FileNotFoundError:
        raise BadInput(f"--disc {location}: no {name} there (a checkpoint folder holds model.safetensors and config.json)") from None


def describe_scorer(spec: str, keep: int | None, *, hand: str = "shadow") -> ScorerIdentity:
    """The identity of ``spec`` from its config.json alone (no weights loaded); ``ValueError`` if it is not a
    discriminator, or (one line naming both) a discriminator of another hand than ``hand``."""
    from ugg.disc.model import CHECKPOINT_KIND

    location = disc_location(spec)
    try:
        document = json.loads(_read(location, "config.json"))
    except json.JSONDecodeError as exc:
        raise BadInput(f"--disc {location}/config.json: not JSON ({exc})") from None
    if not isinstance(document, dict) or document.get("kind") != CHECKPOINT_KIND or "weights_sha256" not in document:
        raise BadInput(f"--disc {location}/config.json: not a {CHECKPOINT_KIND} checkpoint")
    if keep is not None and keep < 1:
        raise BadInput(f"--keep must be at least 1, got {keep}")
    from ugg.hand.registry import describe_mismatch, get_hand

    mismatch = describe_mismatch(f"--disc {location}", checkpoint_hand_identity(document), get_hand(hand))
    if mismatch:
        raise BadInput(mismatch)
    return ScorerIdentity(spec=spec, weights_sha256=str(document["weights_sha256"]), keep=keep)


def checkpoint_hand_identity(document: dict) -> dict:
    """The hand identity (id, and the MJCF digest where recorded) of a checkpoint's config.json: its
    ``hand``, else its model config's ``hand``; checkpoints made before hands were recorded are the ShadowHand's."""
    hand = document.get("hand")
    if isinstance(hand, dict) and "id" in hand:
        return hand
    model = (document.get("config") or {}).get("model") or {}
    return {"id": model.get("hand", "shadow")}


def load_scorer(identity: ScorerIdentity):
    """The discriminator model of ``identity``; refuses weights whose hash is not the recorded one."""
    from ugg.disc.model import discriminator_from_checkpoint_files

    location = disc_location(identity.spec)
    model, document = discriminator_from_checkpoint_files(
        _read(location, "model.safetensors"), _read(location, "config.json"), location
    )
    if document["weights_sha256"] != identity.weights_sha256:
        raise BadInput(f"--disc {location}: weights changed since the round was planned")
    return model
