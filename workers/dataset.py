"""The dataset reader every command, trainer, benchmark and test uses.

A dataset root holds the object catalogue (``objects/``), rounds of labelled
grasps (``rounds/round-KKKK/`` with a manifest each) and quarantines
(``errors/``). :class:`Dataset` reads them through the root's pyarrow
filesystem (a local folder or ``s3://…``):

- ``rounds()`` / ``manifest(k)``: the rounds and their typed manifests;
- ``grasps(rounds, columns, filter)``: the shards the manifests list (never a
  stray or half-written file), with column selection and filters pushed down
  to Parquet; ``grasps_dataset`` gives the ``pyarrow.dataset.Dataset`` for
  reading in batches, ``ray_dataset`` a Ray Dataset for training on a cluster;
- ``catalogue(columns, filter)``: catalogue rows, one per catalogue key (an
  object at a scale under given preparation and decomposition parameters);
- ``grasps_with_objects``: grasps joined with their catalogue rows on
  ``(object_id, scale_key)``, the one scale key (``ugg.conventions.scale_key``);
- ``find_grasp(grasp_id)``: one row by id, reading the ``grasp_id`` column of
  each shard and the row's shard only;
- ``info()``: rounds, rows, success rates, objects and errors (``dataset info``);
- ``versions()`` / ``version(n)`` / ``at_version(n)``: the immutable dataset
  versions (``versions/vNNNN.json``); ``Dataset.at_version(n)`` is a reader
  pinned to exactly the files version ``n`` lists (checked by size, and by
  sha256 unless ``verify=False``), whatever was added or compacted since.

Without project code, the shards read as plain Parquet, e.g. in duckdb:
``SELECT avg(success::INT) FROM 'ROOT/rounds/*/*.parquet'``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from schemas import GRASPS, OBJECTS, validate
from schemas.dataset_version import DatasetVersion, VersionError
from schemas.layout import CATALOGUE_ERROR_SCOPE, MANIFEST, OBJECTS_DIR, ROUNDS_DIR, VERSION, VERSIONS_DIR, round_scope
from schemas.manifest import RoundManifest
from ugg.conventions import N_POINTS, SCALE_KEY_DECIMALS
from ugg.errors import BadInput, UnknownName
from workers.storage import Root

if TYPE_CHECKING:
    import pyarrow.dataset as pads

#: The columns that make a catalogue row unique: an object at a scale, prepared and decomposed one way.
CATALOGUE_KEY = ("object_id", "scale", "prepare_params", "decompose_params")


def scale_key_array(values: pa.Array | pa.ChunkedArray) -> pa.Array:
    """``ugg.conventions.scale_key`` over an Arrow column (float64, rounded alike)."""
    return pc.round(pc.cast(values, pa.float64()), SCALE_KEY_DECIMALS)


def catalogue_filter(catalogue_params: dict) -> pc.Expression:
    """The catalogue rows made under a round's catalogue parameters (``RoundInputs.catalogue_params``:
    its ``prepare`` and ``decompose`` settings), as they are stored (sorted-key JSON)."""
    import json

    return ((pc.field("prepare_params") == json.dumps(catalogue_params["prepare"], sort_keys=True))
            & (pc.field("decompose_params") == json.dumps(catalogue_params["decompose"], sort_keys=True)))


def points_of(table: pa.Table, row: int, column: str = "points") -> np.ndarray:
    """(N_POINTS, 3) float32 of one catalogue row's ``points`` or ``normals``."""
    cell = table.column(column).slice(row, 1).combine_chunks()
    return cell.flatten().flatten().to_numpy(zero_copy_only=False).reshape(N_POINTS, 3)


def batch_points(table: pa.Table, column: str = "points") -> np.ndarray:
    """(rows, N_POINTS, 3) float32 of a whole ``points``/``normals`` column."""
    values = table.column(column).combine_chunks()
    return values.flatten().flatten().to_numpy(zero_copy_only=False).reshape(len(table), N_POINTS, 3)


@dataclass
class Dataset:
    """Read access to one dataset root."""

    root: Root
    #: The version this reader is pinned to (``at_version``); ``None`` reads the root as it is now.
    pinned: DatasetVersion | None = None
    _manifests: dict[int, RoundManifest] = field(default_factory=dict, repr=False)

    @classmethod
    def open(cls, uri: str, version: int | None = None, verify: bool = True) -> Dataset:
        dataset = cls(Root.open(uri))
        return dataset if version is None else dataset.at_version(version, verify=verify)

    # --- versions -----------------------------------------------------------------
    def versions(self) -> list[int]:
        """Numbers of the dataset versions written so far, ascending."""
        found = []
        for path in self.root.list(VERSIONS_DIR, suffix=".json"):
            name = path.rsplit("/", 1)[-1][:-len(".json")]
            if name.startswith("v") and name[1:].isdigit():
                found.append(int(name[1:]))
        return sorted(found)

    def version(self, number: int) -> DatasetVersion:
        path = VERSION.format(version=number)
        if not self.root.exists(path):
            known = self.versions()
            raise FileNotFoundError(f"{self.root.path(path)}: no version {number} (versions: {known or 'none'})")
        return DatasetVersion.from_json(self.root.read_bytes(path).decode(), source=self.root.path(path))

    def latest_version(self) -> DatasetVersion | None:
        known = self.versions()
        return self.version(known[-1]) if known else None

    def at_version(self, number: int, verify: bool = True) -> Dataset:
        """A reader of exactly the files of version ``number``.

        Every file must exist with its recorded size; with ``verify`` its
        sha256 is checked too (one read of every file). Raises
        ``VersionError`` naming the first file that is gone or changed (e.g.
        pruned by ``dataset compact --prune``).
        """
        import pyarrow.fs as pafs

        pinned = self.version(number)
        for record in pinned.files():
            info = self.root.fs.get_file_info(self.root.path(record.path))
            if info.type == pafs.FileType.NotFound:
                raise VersionError(f"version {number}: {record.path} is gone (pruned?); this version cannot be read")
            if info.size != record.bytes:
                raise VersionError(f"version {number}: {record.path} has {info.size} bytes, the version says {record.bytes}")
            if verify:
                if self.root.sha256(record.path) != record.sha256:
                    raise VersionError(f"version {number}: {record.path} changed since the version was written (sha256)")
        return Dataset(self.root, pinned=pinned)

    # --- rounds -----------------------------------------------------------------
    def rounds(self) -> list[int]:
        """Indices of the rounds that have a manifest (pinned: that hold a shard of the version), ascending."""
        if self.pinned is not None:
            return sorted({s.round for s in self.pinned.shards})
        found = []
        for folder in self.root.list_dirs(ROUNDS_DIR):
            name = folder.rsplit("/", 1)[-1]
            if name.startswith("round-") and name[6:].isdigit() and self.root.exists(MANIFEST.format(round=int(name[6:]))):
                found.append(int(name[6:]))
        return sorted(found)

    def manifest(self, round_index: int) -> RoundManifest:
        if round_index not in self._manifests:
            path = MANIFEST.format(round=round_index)
            if not self.root.exists(path):
                raise FileNotFoundError(f"{self.root.path(path)}: no such round")
            self._manifests[round_index] = RoundManifest.from_json(self.root.read_bytes(path).decode(), source=self.root.path(path))
        return self._manifests[round_index]

    def shard_paths(self, rounds: Sequence[int] | None = None) -> list[str]:
        """Root-relative paths of the written shards of ``rounds`` (default: all), in manifest order."""
        if self.pinned is not None:
            return [s.path for s in self.pinned.shards if rounds is None or s.round in set(rounds)]
        chosen = self.rounds() if rounds is None else list(rounds)
        return [path for k in chosen for path, _, _ in self.manifest(k).files()]

    def grasps_dataset(self, rounds: Sequence[int] | None = None) -> pads.Dataset:
        """The shards as one ``pyarrow.dataset`` (schema ``grasps``), for scans in batches."""
        return self.grasps_dataset_of(self.shard_paths(rounds))

    def grasps_dataset_of(self, shard_paths: Sequence[str]) -> pads.Dataset:
        """Given root-relative shard paths as one ``pyarrow.dataset`` (schema ``grasps`` as wide as their
        hand's pose; the hand columns null in shards of schema 1.0).

        The shards must hold one hand's rows (one pose width): a read across hands is refused in one
        line naming the widths; read each hand's rounds on their own (``rounds_of_hand``).
        """
        import pyarrow.dataset as pads
        import pyarrow.parquet as pq

        from schemas import grasps_schema, grasps_width

        paths = [self.root.path(p) for p in shard_paths]
        # A round holds one hand: the first shard of each round's folder says the round's width.
        first_of_round = {}
        for relative, path in zip(shard_paths, paths):
            first_of_round.setdefault(relative.rsplit("/", 1)[0], path)
        widths = set()
        for path in first_of_round.values():
            with self.root.fs.open_input_file(path) as handle:
                widths.add(grasps_width(pq.read_schema(handle)))
        if len(widths) > 1:
            raise BadInput(f"the shards hold rows of hands with {sorted(widths)} joints: read one hand's rounds at a time")
        width = widths.pop() if widths else None
        schema = grasps_schema(width) if width else GRASPS
        return pads.dataset(paths, schema=schema, format="parquet", filesystem=self.root.fs)

    def hand_of_round(self, round_index: int) -> str:
        """The registry id of the hand a round's rows are for (rounds made before hands were recorded:
        the default hand)."""
        from ugg.hand.registry import DEFAULT_HAND

        hand = self.manifest(round_index).inputs.hand
        return hand["id"] if hand else DEFAULT_HAND

    def rounds_of_hand(self, hand_id: str, rounds: Sequence[int] | None = None) -> list[int]:
        """The rounds (of ``rounds``, default all) whose rows are the hand ``hand_id``'s."""
        chosen = self.rounds() if rounds is None else list(rounds)
        return [k for k in chosen if self.hand_of_round(k) == hand_id]

    def grasps(
        self, rounds: Sequence[int] | None = None, columns: Sequence[str] | None = None, filter: pc.Expression | None = None
    ) -> pa.Table:
        """Grasp rows with only ``columns`` read and ``filter`` applied while scanning."""
        return self.grasps_dataset(rounds).to_table(columns=list(columns) if columns else None, filter=filter)

    def ray_dataset(self, rounds: Sequence[int] | None = None, columns: Sequence[str] | None = None):
        """The shards as a Ray Dataset (lazy, streamed), for training on a cluster."""
        import ray.data

        paths = [self.root.path(p) for p in self.shard_paths(rounds)]
        return ray.data.read_parquet(paths, filesystem=self.root.fs, columns=list(columns) if columns else None)

    def find_grasp(self, grasp_id: str, columns: Sequence[str] | None = None) -> dict:
        """The row of one ``grasp_id``: only the id column of each shard is read, then the row's own shard.

        Raises ``KeyError`` naming the root when no shard holds it.
        """
        import pyarrow.parquet as pq

        for path in self.shard_paths():
            with self.root.fs.open_input_file(self.root.path(path)) as handle:
                ids = pq.read_table(handle, columns=["grasp_id"]).column("grasp_id")
                hits = pc.index(ids, grasp_id).as_py()
                if hits >= 0:
                    # A column added by a later schema (``hand`` in 1.1) reads as None from an older shard.
                    present = pq.read_schema(handle).names
                    wanted = [c for c in columns if c in present] if columns else None
                    row = pq.read_table(handle, columns=wanted).slice(hits, 1).to_pylist()[0]
                    return {c: None for c in (columns or ())} | row | {"shard_path": path}
        raise UnknownName(f"no grasp '{grasp_id}' in the shards under {self.root.public_uri}")

    # --- catalogue ----------------------------------------------------------------
    def catalogue(self, columns: Sequence[str] | None = None, filter: pc.Expression | None = None) -> pa.Table:
        """Catalogue rows, one per ``CATALOGUE_KEY`` (parts may overlap when two runs catalogued at once)."""
        import pyarrow.dataset as pads

        listed = [c.path for c in self.pinned.catalogue] if self.pinned is not None else self.root.list(OBJECTS_DIR, ".parquet")
        parts = [self.root.path(p) for p in listed]
        if not parts:
            table = OBJECTS.empty_table()
            return table.select(list(columns)) if columns else table
        wanted = list(dict.fromkeys([*CATALOGUE_KEY, *(columns or OBJECTS.names)]))
        table = pads.dataset(parts, schema=OBJECTS, format="parquet", filesystem=self.root.fs).to_table(
            columns=wanted, filter=filter
        )
        keys = pa.table({
            "object_id": table.column("object_id"), "scale": scale_key_array(table.column("scale")),
            "prepare_params": table.column("prepare_params"), "decompose_params": table.column("decompose_params"),
            "row": pa.array(np.arange(len(table))),
        })
        first = keys.group_by(list(CATALOGUE_KEY), use_threads=False).aggregate([("row", "min")]).column("row_min")
        table = table.take(pa.array(np.sort(first.to_numpy())))
        return table.select(list(columns)) if columns else validate(table.replace_schema_metadata(OBJECTS.metadata), "objects")

    def grasps_with_objects(
        self,
        rounds: Sequence[int] | None = None,
        columns: Sequence[str] | None = None,
        object_columns: Sequence[str] = ("points",),
        filter: pc.Expression | None = None,
        catalogue_filter: pc.Expression | None = None,
    ) -> pa.Table:
        """Grasps joined with their catalogue rows on (object_id, scale key); ``object_columns`` are
        added to each grasp row. ``catalogue_filter`` picks the catalogue parameters when an object
        was catalogued more than one way (default: any, first by catalogue order)."""
        grasps = self.grasps(rounds, columns, filter)
        objects = self.catalogue(["object_id", "scale", *object_columns], catalogue_filter)
        return join_on_scale_key(grasps, objects, object_columns)

    # --- errors -------------------------------------------------------------------
    def errors(self, scope: str) -> pa.Table:
        from workers.errors import read_errors

        return read_errors(self.root, scope)

    # --- summary ------------------------------------------------------------------
    def info(self, hand: str | None = None) -> dict:
        """Rounds, rows, success rates, objects and errors, as plain data (``dataset info``); each round
        names its hand, ``hands`` sums them per hand. ``hand``: only that hand's rounds."""
        rounds = []
        for k in self.rounds() if hand is None else self.rounds_of_hand(hand):
            manifest = self.manifest(k)
            table = self.grasps([k], ["object_id", "success", "success_all6", "status"])
            rows = table.num_rows
            rounds.append({
                "round": k,
                "status": manifest.status,
                "generator": manifest.inputs.generator,
                "hand": manifest.inputs.hand_id,
                "backend": manifest.inputs.backend,
                "protocol": manifest.inputs.protocol,
                "parts": len(manifest.parts),
                "shards": sum(p.shards for p in manifest.parts),
                "rows": rows,
                "objects": len(set(table.column("object_id").to_pylist())),
                "success_rate": _mean(table.column("success")) if rows else None,
                "success_all6_rate": _mean(table.column("success_all6")) if rows else None,
                "errors": self.errors(round_scope(k)).num_rows,
            })
        catalogue = self.catalogue(["object_id", "scale"])
        return {
            "root": self.root.public_uri,
            "version": None if self.pinned is None else self.pinned.version,
            "objects": len(set(catalogue.column("object_id").to_pylist())),
            "catalogue_rows": catalogue.num_rows,
            "catalogue_errors": self.errors(CATALOGUE_ERROR_SCOPE).num_rows,
            "rounds": rounds,
            "rows": sum(r["rows"] for r in rounds),
            "hands": _per_hand(rounds),
        }

    def versions_info(self) -> list[dict]:
        """One summary per version (``dataset info`` lists them)."""
        summaries = []
        for number in self.versions():
            v = self.version(number)
            summaries.append({
                "version": v.version, "parent": v.parent, "created_at": v.created_at, "rows": v.rows,
                "shards": len(v.shards), "catalogue_parts": len(v.catalogue), "generator": v.generator,
                "backend": v.backend, "protocol": v.protocol, "changed": v.changed,
            })
        return summaries


def join_on_scale_key(grasps: pa.Table, objects: pa.Table, object_columns: Sequence[str]) -> pa.Table:
    """Add ``object_columns`` of ``objects`` to each row of ``grasps`` by (object_id, scale key), keeping grasp order."""
    left = pa.table({"object_id": grasps.column("object_id"), "scale_key": scale_key_array(grasps.column("scale")),
                     "_row": pa.array(np.arange(len(grasps)))})
    right = pa.table({"object_id": objects.column("object_id"), "scale_key": scale_key_array(objects.column("scale")),
                      "_object_row": pa.array(np.arange(len(objects)))})
    joined = left.join(right, ["object_id", "scale_key"], join_type="left outer", use_threads=False)
    joined = joined.sort_by("_row")
    object_rows = joined.column("_object_row")
    if object_rows.null_count:
        missing = grasps.column("object_id").take(pc.indices_nonzero(pc.is_null(object_rows))).to_pylist()[:3]
        raise UnknownName(f"{object_rows.null_count} grasp row(s) have no catalogue row, e.g. objects {missing}")
    result = grasps
    for name in object_columns:
        result = result.append_column(name, objects.column(name).take(object_rows))
    return result


def _per_hand(rounds: list[dict]) -> dict[str, dict]:
    """Rows and success rates summed over each hand's rounds (a round holds one hand)."""
    hands: dict[str, dict] = {}
    for r in rounds:
        h = hands.setdefault(r["hand"], {"rounds": [], "rows": 0, "successes": 0.0, "successes_all6": 0.0})
        h["rounds"].append(r["round"])
        h["rows"] += r["rows"]
        h["successes"] += (r["success_rate"] or 0.0) * r["rows"]
        h["successes_all6"] += (r["success_all6_rate"] or 0.0) * r["rows"]
    return {
        name: {"rounds": h["rounds"], "rows": h["rows"],
               "success_rate": h["successes"] / h["rows"] if h["rows"] else None,
               "success_all6_rate": h["successes_all6"] / h["rows"] if h["rows"] else None}
        for name, h in hands.items()
    }


def _mean(values: pa.ChunkedArray) -> float:
    return float(pc.mean(pc.cast(values, pa.float64())).as_py())
