"""``objects add`` / ``objects list``: build and read the object catalogue.

Adding is idempotent: a source already catalogued with the same preparation
and decomposition parameters (the CoACD settings that shape the parts, not
its time budget) at every requested scale is reported as cached and not
touched; new rows go into a new catalogue part named by its content digest,
so two runs adding objects at once never overwrite each other's part.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from schemas.layout import CATALOGUE_ERROR_SCOPE
from ugg.conventions import SCALES, scale_key
from workers.errors import ErrorRecord, write_errors
from workers.stages import StageFailure
from workers.storage import Root

if TYPE_CHECKING:
    from ugg.objects.sources import MeshSource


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
    #: The object id of every source that is catalogued now (quarantined sources are absent).
    object_ids: dict[str, str] = field(default_factory=dict)


def add_objects(
    root_uri: str,
    spec: str | Sequence[MeshSource],
    *,
    runner,
    scales: tuple[float, ...] = SCALES,
    point_base_seed: int = 0,
    prepare_params=None,
    coacd_params=None,
    on_progress: Callable[[int, int], None] | None = None,
    content_ids: Mapping[str, str] | None = None,
) -> AddReport:
    """Prepare and decompose every mesh of ``spec`` (an ``--objects`` argument or the sources
    themselves) into the catalogue at ``root_uri``.

    A source counts as cached when its uri is catalogued with the same parameters at every scale;
    with ``content_ids`` (source uri → object id computed from the file's content, as ``refresh``
    does) a source listed there counts as cached only when *that* object id is, so a file whose
    content changed under the same name is prepared again.
    """
    from ugg.objects.sources import resolve_objects
    from workers.catalogue import PrepareObjectStage, write_catalogue_part
    from workers.dataset import Dataset

    root = Root.open(root_uri)
    sources = resolve_objects(spec) if isinstance(spec, str) else list(spec)
    content_ids = dict(content_ids or {})
    stage = PrepareObjectStage(
        root_uri=root.uri,
        scales=tuple(scales),
        point_base_seed=point_base_seed,
        prepare_params=prepare_params,
        coacd_params=coacd_params,
    )
    report = AddReport(requested=len(sources))

    catalogue = Dataset(root).catalogue(["object_id", "source", "scale", "prepare_params", "decompose_params"])
    signature = (stage.prepare_params.to_json(), stage.coacd_params.key_json())
    columns = [catalogue.column(n).to_pylist() for n in ("object_id", "source", "scale", "prepare_params", "decompose_params")]
    known = {(src, scale_key(sc), pp, dp) for _, src, sc, pp, dp in zip(*columns)}
    # The catalogue key (workers.dataset.CATALOGUE_KEY): a row is new unless the same object, scale
    # and parameters are there, whatever source file it came from.
    present = {(oid, scale_key(sc), pp, dp) for oid, _, sc, pp, dp in zip(*columns)}
    ids = {(src, pp, dp): oid for oid, src, _, pp, dp in zip(*columns)}
    todo = []
    for source in sources:
        if source.uri in content_ids:
            object_id = content_ids[source.uri]
            if all((object_id, scale_key(scale), *signature) in present for scale in stage.scales):
                report.cached += 1
                report.object_ids[source.uri] = object_id
                continue
        elif all((source.uri, scale_key(scale), *signature) in known for scale in stage.scales):
            report.cached += 1
            report.object_ids[source.uri] = ids[(source.uri, *signature)]
            continue
        todo.append(source)

    rows = []
    done = report.cached
    if on_progress:
        on_progress(done, len(sources))
    for index, outcome in runner.map(stage, todo):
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
            report.object_ids[source.uri] = outcome.object_id
            report.decomposed += 0 if outcome.parts_cached or outcome.parts_method == "source" else 1
            report.fallbacks += outcome.parts_method == "convex_hull_fallback"
            for row in outcome.rows:
                key = (row["object_id"], scale_key(row["scale"]), row["prepare_params"], row["decompose_params"])
                if key not in present:
                    present.add(key)
                    rows.append(row)
        done += 1
        if on_progress:
            on_progress(done, len(sources))

    # Rows are sorted so that the part's bytes do not depend on completion order.
    rows.sort(key=lambda r: (r["source"], r["scale"]))
    if rows:
        report.catalogue_part = write_catalogue_part(root, rows)
        report.rows_written = len(rows)
    report.errors.sort(key=lambda e: e.input)
    report.errors_part = write_errors(root, CATALOGUE_ERROR_SCOPE, report.errors)
    return report


def list_objects(root_uri: str) -> list[dict]:
    """One summary dict per catalogued object (its scales folded into one entry)."""
    from workers.dataset import Dataset

    table = Dataset.open(root_uri).catalogue()
    summary: dict[str, dict] = {}
    keep = ("object_id", "name", "source", "scale", "parts_count", "parts_method", "watertight")
    for row in table.select(list(keep)).to_pylist():
        entry = summary.setdefault(
            row["object_id"],
            {k: row[k] for k in keep if k != "scale"} | {"scales": []},
        )
        entry["scales"].append(round(row["scale"], 4))
    return sorted(summary.values(), key=lambda e: (e["source"], e["object_id"]))
