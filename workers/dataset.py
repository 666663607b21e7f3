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
- ``info()``: rounds, rows, success rates, objects and errors (``dataset info``).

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
from schemas.layout import CATALOGUE_ERROR_SCOPE, MANIFEST, OBJECTS_DIR, ROUNDS_DIR, round_scope
from schemas.manifest import RoundManifest
from ugg.conventions import N_POINTS, SCALE_KEY_DECIMALS
from workers.storage import Root

if TYPE_CHECKING:
    import pyarrow.dataset as pads

#: The columns that make a catalogue row unique: an object at a scale, prepared and decomposed one way.
CATALOGUE_KEY = ("object_id", "scale", "prepare_params", "decompose_params")


def scale_key_array(values: pa.Array | pa.ChunkedArray) -> pa.Array:
    """``ugg.conventions.scale_key`` over an Arrow column (float64, rounded alike)."""
    return pc.round(pc.cast(values, pa.float64()), SCALE_KEY_DECIMALS)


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
    _manifests: dict[int, RoundManifest] = field(default_factory=dict, repr=False)

    @classmethod
    def open(cls, uri: str) -> Dataset:
        return cls(Root.open(uri))

    # --- rounds -----------------------------------------------------------------
    def rounds(self) -> list[int]:
        """Indices of the rounds that have a manifest, ascending."""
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
        chosen = self.rounds() if rounds is None else list(rounds)
        return [record.path for k in chosen for _, _, record in self.manifest(k).shard_records()]

    def grasps_dataset(self, rounds: Sequence[int] | None = None) -> pads.Dataset:
        """The shards as one ``pyarrow.dataset`` (schema ``grasps``), for scans in batches."""
        return self.grasps_dataset_of(self.shard_paths(rounds))

    def grasps_dataset_of(self, shard_paths: Sequence[str]) -> pads.Dataset:
        """Given root-relative shard paths as one ``pyarrow.dataset`` (schema ``grasps``)."""
        import pyarrow.dataset as pads

        paths = [self.root.path(p) for p in shard_paths]
        return pads.dataset(paths, schema=GRASPS, format="parquet", filesystem=self.root.fs)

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
                    row = pq.read_table(handle, columns=list(columns) if columns else None).slice(hits, 1)
                    return row.to_pylist()[0] | {"shard_path": path}
        raise KeyError(f"no grasp '{grasp_id}' in the shards under {self.root.uri}")

    # --- catalogue ----------------------------------------------------------------
    def catalogue(self, columns: Sequence[str] | None = None, filter: pc.Expression | None = None) -> pa.Table:
        """Catalogue rows, one per ``CATALOGUE_KEY`` (parts may overlap when two runs catalogued at once)."""
        import pyarrow.dataset as pads

        parts = [self.root.path(p) for p in self.root.list(OBJECTS_DIR, suffix=".parquet")]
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
    def info(self) -> dict:
        """Rounds, rows, success rates, objects and errors, as plain data (``dataset info``)."""
        rounds = []
        for k in self.rounds():
            manifest = self.manifest(k)
            table = self.grasps([k], ["object_id", "success", "success_all6", "status"])
            rows = table.num_rows
            rounds.append({
                "round": k,
                "status": manifest.status,
                "generator": manifest.inputs.generator,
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
            "root": self.root.uri,
            "objects": len(set(catalogue.column("object_id").to_pylist())),
            "catalogue_rows": catalogue.num_rows,
            "catalogue_errors": self.errors(CATALOGUE_ERROR_SCOPE).num_rows,
            "rounds": rounds,
            "rows": sum(r["rows"] for r in rounds),
        }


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
        raise KeyError(f"{object_rows.null_count} grasp row(s) have no catalogue row, e.g. objects {missing}")
    result = grasps
    for name in object_columns:
        result = result.append_column(name, objects.column(name).take(object_rows))
    return result


def _mean(values: pa.ChunkedArray) -> float:
    return float(pc.mean(pc.cast(values, pa.float64())).as_py())
