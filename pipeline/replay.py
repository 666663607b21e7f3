"""``ugg-pipeline replay``: re-run one labelled grasp and write it as an MCAP file.

The grasp is found by id in the round shards under ROOT; its object comes from
the catalogue and caches of the same ROOT, its protocol from the row's own
``protocol_params``, so the replay is the trial that labelled it (another
backend may be asked for, to compare engines).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ugg.errors import UnknownName
from workers.storage import Root


@dataclass(frozen=True)
class LabelledGrasp:
    grasp_id: str
    object_id: str
    scale: float
    hand_pose: np.ndarray
    backend: str
    protocol_params: str
    dir_held: tuple[bool, ...]
    shard_path: str
    #: The row's hand (``None`` in shards of schema 1.0: the ShadowHand).
    hand: str | None = None


def find_grasp(root: Root, grasp_id: str) -> LabelledGrasp:
    """The row of ``grasp_id`` in any round's shards; ``KeyError`` naming ROOT if absent."""
    from workers.dataset import Dataset

    columns = ["grasp_id", "object_id", "scale", "hand_pose", "backend", "protocol_params", "dir_held", "hand"]
    row = Dataset(root).find_grasp(grasp_id, columns)
    return LabelledGrasp(
        grasp_id=grasp_id,
        object_id=row["object_id"],
        scale=float(row["scale"]),
        hand_pose=np.asarray(row["hand_pose"], np.float32),
        backend=row["backend"],
        protocol_params=row["protocol_params"],
        dir_held=tuple(row["dir_held"]),
        shard_path=row["shard_path"],
        hand=row["hand"],
    )


def object_ref(root: Root, object_id: str, scale: float):
    """The catalogue reference of (object_id, scale) in ROOT."""
    import pyarrow.compute as pc

    from ugg.conventions import scale_key
    from workers.catalogue import object_refs
    from workers.dataset import Dataset

    for ref in object_refs(Dataset(root).catalogue(None, pc.field("object_id") == object_id)):
        if ref.key == (object_id, scale_key(scale)):
            return ref
    raise UnknownName(f"object {object_id} at scale {scale:g} is not in the catalogue of {root.public_uri}")


def replay_grasp(root_uri: str, grasp_id: str, out: str | Path, backend: str | None = None, direction: str | None = None):
    """Re-run one grasp and write ``out`` (.mcap); returns the recorder's ``TrialRecording``."""
    from workers.catalogue import load_instance
    from workers.mcap_recorder import default_direction, record_trial
    from workers.trials import make_backend, protocol_from_json

    root = Root.open(root_uri)
    grasp = find_grasp(root, grasp_id)
    obj = load_instance(root.uri, object_ref(root, grasp.object_id, grasp.scale))
    # The row's hand (null in shards of schema 1.0: the ShadowHand) is simulated and drawn.
    hand = grasp.hand or "shadow"
    engine = make_backend(backend or grasp.backend, protocol_from_json(grasp.protocol_params), hand=hand)
    return record_trial(engine, obj, grasp.hand_pose, out, direction=direction or default_direction(grasp.dir_held))
