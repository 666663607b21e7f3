"""``objects add`` / ``objects list``: build and read the object catalogue.

Adding is idempotent: a source already catalogued with the same preparation
and decomposition parameters at every requested scale is reported as cached
and not touched; new (object, scale) rows go into a new catalogue part.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from orchestration.executors import StageFailure
from schemas.layout import CATALOGUE_ERROR_SCOPE
from ugg.conventions import SCALES
from workers.errors import ErrorRecord, write_errors
from workers.storage import Root


@dataclass
class AddReport:
    """What one ``objects add`` did."""

    requested: int = 0
    cached: int = 0
    prepared: int = 0
    decomposed: int = 0
    fallbacks: int = 0
    rows_written: int = 0
    catalogue_part: str | None = None
    errors_part: str | None = None
    errors: list[ErrorRecord] = field(default_factory=list)


def add_objects(
    root_uri: str,
    spec: str,
    *,
    executor,
    scales: tuple[float, ...] = SCALES,
    point_base_seed: int = 0,
    prepare_params=None,
    coacd_params=None,
    on_progress: Callable[[int, int], None] | None = None,
) -> AddReport:
    """Prepare and decompose every mesh of ``spec`` into the catalogue at ``root_uri``."""
    from ugg.objects.sources import resolve_objects
    from workers.catalogue import PrepareObjectStage, next_catalogue_part, read_catalogue, rows_to_table

    root = Root.open(root_uri)
    sources = resolve_objects(spec)
    stage = PrepareObjectStage(
        root_uri=root.uri,
        scales=tuple(scales),
        point_base_seed=point_base_seed,
        prepare_params=prepare_params,
        coacd_params=coacd_params,
    )
    report = AddReport(requested=len(sources))

    catalogue = read_catalogue(root)
    known = _catalogued(catalogue)
    signature = (stage.prepare_params.to_json(), stage.coacd_params.to_json())
    todo = []
    for source in sources:
        if all((source.uri, _scale_key(scale), *signature) in known for scale in stage.scales):
            report.cached += 1
        else:
            todo.append(source)
    present = {
        (oid, _scale_key(sc))
        for oid, sc in zip(catalogue.column("object_id").to_pylist(), catalogue.column("scale").to_pylist())
    }

    rows = []
    done = report.cached
    if on_progress:
        on_progress(done, len(sources))
    for index, outcome in executor.map(stage, todo):
        source = todo[index]
        if isinstance(outcome, StageFailure):
            report.errors.append(
                ErrorRecord(
                    stage=stage.name,
                    input=source.uri,
                    reason=outcome.reason,
                    traceback_digest=outcome.traceback_digest,
                )
            )
        else:
            report.prepared += 1
            report.decomposed += 0 if outcome.parts_cached or outcome.parts_method == "source" else 1
            report.fallbacks += outcome.parts_method == "convex_hull_fallback"
            for row in outcome.rows:
                key = (row["object_id"], _scale_key(row["scale"]))
                if key not in present:
                    present.add(key)
                    rows.append(row)
        done += 1
        if on_progress:
            on_progress(done, len(sources))

    # Rows are sorted so that the part's bytes do not depend on completion order.
    rows.sort(key=lambda r: (r["source"], r["scale"]))
    if rows:
        report.catalogue_part = next_catalogue_part(root)
        root.write_table_atomic(report.catalogue_part, rows_to_table(rows))
        report.rows_written = len(rows)
    report.errors.sort(key=lambda e: e.input)
    report.errors_part = write_errors(root, CATALOGUE_ERROR_SCOPE, report.errors)
    return report


def _scale_key(value: float) -> float:
    # Scales are stored as float32: compare them at a precision both sides share.
    return round(float(value), 6)


def _catalogued(catalogue) -> set[tuple]:
    columns = [catalogue.column(n).to_pylist() for n in ("source", "scale", "prepare_params", "decompose_params")]
    return {(src, _scale_key(sc), pp, dp) for src, sc, pp, dp in zip(*columns)}


def list_objects(root_uri: str) -> list[dict]:
    """One summary dict per catalogued object (its scales folded into one entry)."""
    from workers.catalogue import read_catalogue

    table = read_catalogue(Root.open(root_uri))
    summary: dict[str, dict] = {}
    keep = ("object_id", "name", "source", "scale", "parts_count", "parts_method", "watertight")
    for row in table.select(list(keep)).to_pylist():
        entry = summary.setdefault(
            row["object_id"],
            {k: row[k] for k in keep if k != "scale"} | {"scales": []},
        )
        entry["scales"].append(round(row["scale"], 4))
    return sorted(summary.values(), key=lambda e: (e["source"], e["object_id"]))
