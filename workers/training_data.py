"""Training batches straight from the shards: grasps joined with their object's point cloud, split by object.

Used by ``train-disc`` and ``train-gen``. The shards are scanned in record
batches through the dataset reader (``workers.dataset``), never loaded whole,
so a dataset larger than memory trains; only the catalogue's point clouds of
the objects in play are held (24 KiB per object and scale).

Splits are by object, never by row: an object is in the validation set when a
seeded hash of its id falls under the validation fraction, so the same seed
gives the same split however the rows are cut into shards, and no object's
grasps leak across. Rows whose ``status`` is not ``ok`` are left out and
counted.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from ugg.conventions import N_CONTACTS, scale_key
from ugg.errors import BadInput
from workers.dataset import Dataset, batch_points, scale_key_array

#: Columns a training batch reads from the shards.
TRAINING_COLUMNS = ("grasp_id", "object_id", "scale", "hand_pose", "contact_anchors", "success", "success_all6", "status")


def in_validation(object_id: str, seed: int, fraction: float) -> bool:
    """Whether ``object_id`` is held out for validation under ``seed``: a hash, so it never depends on row order."""
    value = int.from_bytes(hashlib.sha256(f"{seed}|{object_id}".encode()).digest()[:8], "big") / 2**64
    return value < fraction


@dataclass(frozen=True)
class Split:
    """Which objects train and which validate, and what was left out."""

    train_objects: tuple[str, ...]
    validation_objects: tuple[str, ...]
    seed: int
    fraction: float

    def to_dict(self) -> dict:
        return {"seed": self.seed, "validation_fraction": self.fraction,
                "train_objects": list(self.train_objects), "validation_objects": list(self.validation_objects)}


@dataclass
class GraspSource:
    """Batches of labelled grasps of some rounds, with their point clouds, for one side of a split."""

    dataset: Dataset
    rounds: Sequence[int] | None
    label: str = "success"
    only_successful: bool = False
    objects: frozenset[str] | None = None
    #: Also yield each row's outward ``normals`` (for a model whose ``config.needs_normals``).
    with_normals: bool = False
    #: (object_id, scale key) → its catalogue points and, with ``with_normals``, normals (else None).
    _clouds: dict[tuple[str, float], tuple[np.ndarray, np.ndarray | None]] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if self.label not in ("success", "success_all6"):
            raise BadInput(f"--label must be success or success_all6, got {self.label!r}")

    def _filter(self) -> pc.Expression:
        condition = pc.field("status") == "ok"
        if self.only_successful:
            condition = condition & pc.field(self.label)
        if self.objects is not None:
            condition = condition & pc.field("object_id").isin(sorted(self.objects))
        return condition

    def counts(self) -> dict:
        """Rows kept, rows left out for an error status, and the class balance of the kept ones."""
        scanned = self.dataset.grasps(self.rounds, ["object_id", "status", self.label])
        if self.objects is not None:
            scanned = scanned.filter(pc.field("object_id").isin(sorted(self.objects)))
        ok = pc.equal(scanned.column("status"), "ok")
        kept = scanned.filter(ok)
        positives = int(pc.sum(pc.cast(kept.column(self.label), pa.int64())).as_py() or 0)
        return {"rows": kept.num_rows, "error_rows": scanned.num_rows - kept.num_rows,
                "positives": positives, "negatives": kept.num_rows - positives}

    def _load_points(self, keys: set[tuple[str, float]]) -> None:
        missing = keys - set(self._clouds)
        if not missing:
            return
        ids = sorted({k[0] for k in missing})
        columns = ["object_id", "scale", "points"] + (["normals"] if self.with_normals else [])
        table = self.dataset.catalogue(columns, pc.field("object_id").isin(ids))
        points = batch_points(table)
        normals = batch_points(table, "normals") if self.with_normals else None
        for i, (oid, scale) in enumerate(zip(table.column("object_id").to_pylist(), table.column("scale").to_pylist())):
            self._clouds.setdefault((oid, scale_key(scale)), (points[i], None if normals is None else normals[i]))

    def batches(self, batch_size: int, seed: int | None = None, shuffle_buffer: int = 4096) -> Iterator[dict]:
        """Dicts of numpy arrays: ``points`` (B, N, 3), ``hand_pose`` (B, 31), ``anchors`` (B, 5, 3),
        ``anchor_mask`` (B,), ``label`` (B,) int64, ``object_id``, ``group_key`` (object@scale) and
        ``grasp_id`` lists; with ``with_normals`` also ``normals`` (B, N, 3).

        With a ``seed``, shards are visited in a seeded order and rows shuffled
        within a buffer of ``shuffle_buffer`` rows (memory stays bounded).
        """
        rng = np.random.default_rng(seed) if seed is not None else None
        paths = self.dataset.shard_paths(self.rounds)
        if rng is not None:
            paths = [paths[i] for i in rng.permutation(len(paths))]
        buffer: list[pa.Table] = []
        buffered = 0
        for path in paths:
            table = self.dataset.grasps_dataset_of([path]).to_table(columns=list(TRAINING_COLUMNS), filter=self._filter())
            if not table.num_rows:
                continue
            buffer.append(table)
            buffered += table.num_rows
            if buffered >= max(shuffle_buffer, batch_size):
                yield from self._emit(pa.concat_tables(buffer), batch_size, rng, keep_tail=True, out=buffer)
                buffered = sum(t.num_rows for t in buffer)
        if buffer:
            yield from self._emit(pa.concat_tables(buffer), batch_size, rng, keep_tail=False, out=buffer)

    def _emit(self, table: pa.Table, batch_size: int, rng, keep_tail: bool, out: list) -> Iterator[dict]:
        order = rng.permutation(table.num_rows) if rng is not None else np.arange(table.num_rows)
        full = (table.num_rows // batch_size) * batch_size if keep_tail else table.num_rows
        out.clear()
        for start in range(0, full, batch_size):
            yield self._arrays(table.take(pa.array(order[start : start + batch_size])))
        if keep_tail and full < table.num_rows:
            out.append(table.take(pa.array(order[full:])))

    def _arrays(self, table: pa.Table) -> dict:
        keys = list(zip(table.column("object_id").to_pylist(), scale_key_array(table.column("scale")).to_pylist()))
        self._load_points(set(keys))
        poses = table.column("hand_pose").combine_chunks().flatten().to_numpy(zero_copy_only=False).reshape(-1, table.schema.field("hand_pose").type.list_size)
        anchors_column = table.column("contact_anchors").combine_chunks()
        mask = ~np.asarray(anchors_column.is_null(), dtype=bool)
        anchors = np.zeros((len(table), N_CONTACTS, 3), np.float32)
        if mask.any():
            present = anchors_column.filter(pa.array(mask)).flatten().to_numpy(zero_copy_only=False)
            anchors[mask] = present.reshape(-1, N_CONTACTS, 3)
        arrays = {
            "points": np.stack([self._clouds[k][0] for k in keys]).astype(np.float32),
            "hand_pose": poses.astype(np.float32),
            "anchors": anchors,
            "anchor_mask": mask,
            "label": np.asarray(table.column(self.label).to_numpy(zero_copy_only=False), dtype=np.int64),
            "object_id": table.column("object_id").to_pylist(),
            # The unit of "n kept of m": one (object, scale).
            "group_key": [f"{oid}@{sc:g}" for oid, sc in keys],
            "grasp_id": table.column("grasp_id").to_pylist(),
        }
        if self.with_normals:
            arrays["normals"] = np.stack([self._clouds[k][1] for k in keys]).astype(np.float32)
        return arrays


def training_rounds(dataset: Dataset, rounds: Sequence[int] | None) -> list[int]:
    """The rounds a trainer reads: ``rounds`` as asked (every round when ``None``), each of which must exist."""
    chosen = list(rounds) if rounds is not None else dataset.rounds()
    if not chosen:
        raise BadInput(f"{dataset.root.public_uri} has no labelled rounds to train from")
    missing = sorted(set(chosen) - set(dataset.rounds()))
    if missing:
        raise BadInput(f"--rounds: {dataset.root.public_uri} has no round {missing[0]} (it has {dataset.rounds()})")
    return chosen


def hand_rounds(dataset: Dataset, rounds: Sequence[int] | None, hand: str) -> list[int]:
    """The rounds a trainer of ``hand`` reads: every round of that hand when ``rounds`` is ``None``; the
    asked rounds otherwise, each of which must hold that hand (a model learns one hand)."""
    if rounds is None:
        chosen = dataset.rounds_of_hand(hand, training_rounds(dataset, None))
        if not chosen:
            raise BadInput(f"{dataset.root.uri} has no labelled rounds of hand {hand!r} "
                             f"(its rounds hold {sorted({dataset.hand_of_round(k) for k in dataset.rounds()})})")
        return chosen
    chosen = training_rounds(dataset, rounds)
    for k in chosen:
        if dataset.hand_of_round(k) != hand:
            raise BadInput(f"--rounds: round {k} holds hand {dataset.hand_of_round(k)!r}, not {hand!r} (--hand)")
    return chosen


def _held_out_ids(dataset: Dataset, objects: Sequence[str], tokens: Sequence[str]) -> set[str]:
    """The object ids that ``tokens`` (ids or catalogue names) stand for: an id with rows or in the
    catalogue stands for itself, a name for every catalogued object of that name."""
    catalogue = dataset.catalogue(["object_id", "name"])
    names: dict[str, set[str]] = {}
    for object_id, name in zip(catalogue.column("object_id").to_pylist(), catalogue.column("name").to_pylist()):
        names.setdefault(name, set()).add(object_id)
    known = set(objects) | {i for ids in names.values() for i in ids}
    held: set[str] = set()
    for token in tokens:
        if token in known:
            held.add(token)
        elif token in names:
            held |= names[token]
        else:
            shown = sorted(names)[:8]
            raise BadInput(f"held-out object {token!r} is neither an object id nor a catalogued name of "
                           f"{dataset.root.public_uri} (names: {', '.join(shown)}{', ...' if len(names) > 8 else ''})")
    return held


def split_objects(dataset: Dataset, rounds: Sequence[int] | None, seed: int, fraction: float,
                  held_out: Sequence[str] = ()) -> Split:
    """The train/validation split of the objects that have rows in ``rounds``.

    ``held_out`` names the validation objects outright (a loop's or an
    evaluation's held-out list), by object id or catalogue name; a token that is
    neither raises ``BadInput`` (a held-out list that silently held out nothing
    would train on the objects meant for testing). Otherwise a seeded hash picks
    ``fraction`` of them.
    """
    objects = sorted(set(dataset.grasps(rounds, ["object_id"]).column("object_id").to_pylist()))
    if held_out:
        held = tuple(sorted(_held_out_ids(dataset, objects, held_out)))
        return Split(tuple(o for o in objects if o not in set(held)), held, seed, fraction)
    validation = tuple(o for o in objects if in_validation(o, seed, fraction))
    if objects and not validation and fraction > 0:
        validation = (min(objects, key=lambda o: hashlib.sha256(f"{seed}|{o}".encode()).hexdigest()),)
    train = tuple(o for o in objects if o not in validation)
    return Split(train, validation, seed, fraction)
