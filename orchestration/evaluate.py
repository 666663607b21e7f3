"""``ugg-pipeline eval``: the paper's Table 1 columns and breakdown rows for any generator on any objects.

An evaluation labels the generator's candidates with the round engine
(``orchestration.rounds.run_round``) into a dataset root of its own,
``ROOT/evals/<name>/``, so evaluations never mix with training rounds, and a
rerun of the same evaluation finds every shard written and labels nothing.
Before labelling, the normalised meshes and CoACD parts that ROOT's catalogue
already holds for the evaluated sources are copied into the evaluation's cache
(content-addressed files, so a copy is the same file), which spares CoACD; the
catalogue rows themselves are made again there (normalisation and point
sampling, seconds), as ``objects add`` would.

Breakdown rows (the paper's Table 2):

- ``raw``: the generator as it samples; for a generator with test-time
  adaptation (``ugg``), its spec with ``tta_steps=0`` (round 0);
- ``tta``: the spec as given, adaptation on (round 1; only for such generators);
- ``disc``: with ``--disc``, the last round's candidates are all scored by the
  discriminator when they are labelled (``disc_score``) and the top ``keep`` of
  each (object, scale) by score are this row: the same choice ``label --disc
  --keep`` makes (``ugg.disc.scoring.top_n_per_group``, ties to the lower
  candidate index), at no extra simulation.

Columns per row: ``success`` and ``success_all6`` are the shards' labels (the
protocol already requires max penetration < 5 mm for both,
``docs/protocol.md``), ``pen_mm`` the mean of ``max_penetration_m`` in mm,
``q1`` the mean of ``ugg.metrics.q1`` over the rows' hand poses on their
catalogue point clouds, ``h_mean``/``h_std`` the joint-angle entropy
(``ugg.metrics.entropy``, nats; ``*_bits`` in bits) and ``candidates`` the
row count. Only the candidates this evaluation asks for are read (the first
``M`` of each requested (object, scale), by grasp id), so an evaluation root
that grew under a larger request still gives this request's numbers.

Outputs, under ``ROOT/reports/eval-<name>/``: ``eval.json``, ``eval.md`` and
``eval.png``.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from schemas.layout import EVAL_REPORT, EVAL_ROOT, Q1_CACHE
from ugg.conventions import scale_key
from ugg.errors import BadInput
from ugg.metrics.q1 import Q1Params
from workers.storage import Root, public_uri

#: The paper's protocol: the discriminator keeps 30 of 40 candidates (75 %).
PAPER_CANDIDATES, PAPER_KEEP = 40, 30
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")
TABLE_KEYS = ("success", "success_all6", "q1", "pen_mm", "h_mean", "h_std", "h_mean_bits", "h_std_bits", "candidates")


@dataclass(frozen=True)
class EvalRequest:
    """What ``ugg-pipeline eval`` asks for."""

    root: str
    generator: str
    objects: str
    disc: str | None = None
    #: Candidates the discriminator row keeps per (object, scale); default 75 % of M (30 of 40).
    keep: int | None = None
    candidates_per_object: int = PAPER_CANDIDATES
    scales: tuple[float, ...] = (0.08, 0.10)
    backend: str = "sapien"
    protocol: str | None = None
    seed: int = 0
    #: The evaluation's folder under ROOT/evals/ (default: the generator id and a digest of what fixes the rounds).
    name: str | None = None
    shards: int = 8
    q1: Q1Params = field(default_factory=Q1Params)
    #: The registered hand of the generator's grasps (every labelled round of the evaluation holds it).
    hand: str = "shadow"


@dataclass(frozen=True)
class BreakdownRow:
    """One row of the breakdown: its name, the generator spec and round that label it, and the scorer."""

    name: str
    generator: str
    round: int
    disc: str | None = None


def default_keep(candidates_per_object: int) -> int:
    """The paper's 30 of 40, scaled to M candidates (at least 1)."""
    return max(1, round(candidates_per_object * PAPER_KEEP / PAPER_CANDIDATES))


def raw_variant(spec: str, params: dict) -> str | None:
    """The spec of the generator without test-time adaptation, or ``None`` when it has none
    (``ugg:DIR,k=v`` → ``ugg:DIR,k=v,tta_steps=0``)."""
    if int(params.get("tta_steps", 0) or 0) <= 0:
        return None
    from ugg.generators import parse_spec

    return parse_spec(spec)[1].with_overrides(tta_steps=0).format()


def plan_rows(request: EvalRequest) -> list[BreakdownRow]:
    """The labelled rounds of an evaluation: ``raw`` (round 0) and, where the generator adapts, ``tta``
    (round 1); the last is scored by ``--disc``. The ``disc`` row is derived from the last round."""
    from ugg.generators import describe_generator

    identity = describe_generator(request.generator, request.hand)
    raw = raw_variant(request.generator, json.loads(identity.params_json))
    if raw is None:
        return [BreakdownRow("raw", request.generator, 0, request.disc)]
    return [BreakdownRow("raw", raw, 0), BreakdownRow("tta", request.generator, 1, request.disc)]


def check_name(name: str) -> str:
    """``name`` if it can name a folder (``ValueError`` otherwise)."""
    if not _NAME.match(name):
        raise BadInput(f"{name!r}: use letters, digits, '.', '_' and '-' (up to 100, not first '.', '_' or '-')")
    return name


def eval_name(request: EvalRequest, rows: list[BreakdownRow]) -> str:
    """``--name``, checked, or ``<generator id>-<digest of generators, scorer, backend, protocol, seed>``."""
    if request.name is not None:
        return check_name(request.name)
    from orchestration.rounds import round_inputs

    digests = []
    for row in rows:
        inputs = round_inputs(row.generator, request.backend, request.protocol, request.seed, row.disc,
                              hand=hand)[0]
        digests.append(inputs.digest())
    from ugg.generators import describe_generator

    generator_id = describe_generator(request.generator, request.hand).id
    return f"{generator_id}-{hashlib.sha256(' '.join(digests).encode()).hexdigest()[:10]}"


def eval_root_uri(root_uri: str, name: str) -> str:
    return Root.open(root_uri).uri_of(EVAL_ROOT.format(name=name))


def seed_cache(root: Root, eval_root: Root, source_uris: set[str]) -> int:
    """Copy the normalised meshes and convex parts ROOT's catalogue holds for ``source_uris`` into the
    evaluation root, where it lacks them; returns the number of files copied."""
    from workers.dataset import Dataset

    if not root.list("objects", ".parquet"):
        return 0
    table = Dataset(root).catalogue(["source", "mesh_ref", "parts_ref"])
    refs = {ref for source, mesh, parts in zip(*(table.column(c).to_pylist() for c in ("source", "mesh_ref", "parts_ref")))
            if source in source_uris for ref in (mesh, parts)}
    copied = 0
    for ref in sorted(refs):
        if root.exists(ref) and not eval_root.exists(ref):
            eval_root.write_bytes_atomic(ref, root.read_bytes(ref))
            copied += 1
    return copied


def run_eval(
    request: EvalRequest,
    *,
    runner,
    on_event: Callable[[str, dict], None] = lambda kind, info: None,
    log: Callable[[str], None] = lambda line: None,
) -> dict:
    """Label the breakdown's rounds (resumably), compute the tables and write the reports; returns eval.json's content."""
    from orchestration.rounds import RoundRequest, run_round
    from ugg.objects.sources import resolve_objects

    if request.keep is not None and request.disc is None:
        raise BadInput("--keep needs --disc: candidates are ranked by a discriminator")
    if request.candidates_per_object < 1:
        raise BadInput("--candidates-per-object must be at least 1")
    keep = request.keep if request.keep is not None else default_keep(request.candidates_per_object)
    rows = plan_rows(request)
    name = eval_name(request, rows)
    root = Root.open(request.root)
    eval_root = Root.open(eval_root_uri(root.uri, name))
    sources = resolve_objects(request.objects)
    copied = seed_cache(root, eval_root, {s.uri for s in sources})
    log(f"eval {name}: {len(sources)} objects, rounds {', '.join(f'{r.round} ({r.name})' for r in rows)} in {eval_root.public_uri}"
        + (f"; {copied} cached meshes/parts copied from ROOT" if copied else ""))

    summaries = {}
    for row in rows:
        summary = run_round(
            RoundRequest(root=eval_root.uri, objects=request.objects, generator=row.generator, shards=request.shards,
                         round=row.round, candidates_per_object=request.candidates_per_object, scales=request.scales,
                         backend=request.backend, protocol=request.protocol, seed=request.seed, disc=row.disc,
                         sources=tuple(sources), hand=request.hand),
            runner=runner, on_event=on_event,
        )
        summaries[row.name] = summary
        done = "nothing new" if summary.nothing_to_do else f"{summary.shards_written} shards written"
        log(f"eval {name}: round {row.round} ({row.name}): {summary.rows} rows, {done}")

    tables, details = compute_tables(eval_root, request, rows, sources, keep, log)
    document = _document(request, rows, name, eval_root, tables, details, keep, sources)
    write_reports(root, name, document)
    from orchestration.report_html import render_report
    from workers.scorers import disc_location

    page = render_report(root.uri_of(EVAL_REPORT.format(name=name, kind="html")), f"eval {name}", tables, eval_root.uri,
                         [r.round for r in rows], held_out_objects=document["held_out_objects"] or (),
                         disc_dir=disc_location(request.disc) if request.disc else None, page="eval",
                         per_row={"per_scale": document["per_scale"], "per_object": document["per_object"]},
                         name_roots=[root.uri] if root.list("objects", ".parquet") else [])
    log(f"eval {name}: report {public_uri(page)}")
    return document


# ------------------------------------------------------------------------------------------- tables


def requested_rows(dataset, row: BreakdownRow, request: EvalRequest, object_ids: set[str]):
    """The round's rows this request asks for (first M candidates of each requested (object, scale),
    every recorded grasp for a replay), joined with their catalogue points and normals, with each
    row's candidate index; a ``pyarrow.Table`` in (object, scale, index) order."""
    import pyarrow as pa
    import pyarrow.compute as pc

    from ugg.generators import describe_generator
    from workers.plan import grasp_id

    identity = describe_generator(row.generator, request.hand)
    manifest = dataset.manifest(row.round)
    scales = {scale_key(s) for s in request.scales}
    index_of: dict[str, int] = {}
    for part in manifest.parts:
        for d in part.draws:
            if d.object_id not in object_ids or (not identity.decides_counts and scale_key(d.scale) not in scales):
                continue
            last = d.first + d.count if identity.decides_counts else min(d.first + d.count, request.candidates_per_object)
            for i in range(d.first, last):
                index_of[grasp_id(d.object_id, d.scale, identity.key, row.round, d.seed, i)] = i
    from workers.dataset import catalogue_filter

    columns = ["grasp_id", "object_id", "object_name", "scale", "hand_pose", "disc_score", "success", "success_all6",
               "max_penetration_m", "status"]
    table = dataset.grasps_with_objects([row.round], columns, ("points", "normals"),
                                        filter=pc.field("grasp_id").isin(list(index_of)), catalogue_filter=catalogue_filter(manifest.inputs.catalogue_params))
    table = table.append_column("candidate", pa.array([index_of[g] for g in table.column("grasp_id").to_pylist()], pa.int64()))
    table = table.append_column("scale_key", pa.array([scale_key(s) for s in table.column("scale").to_pylist()]))
    return table.sort_by([("object_id", "ascending"), ("scale_key", "ascending"), ("candidate", "ascending")])


def q1_of_rows(eval_root: Root, table, round_index: int, params: Q1Params, hand: str = "shadow") -> np.ndarray:
    """Q1 of every row (``ugg.metrics.q1``) of ``hand``, per (object, scale) at once; cached per round by grasp id."""
    import pyarrow as pa

    from ugg.metrics.q1 import q1
    from workers.dataset import batch_points

    params_digest = hashlib.sha256(json.dumps(params.__dict__, sort_keys=True).encode()).hexdigest()[:10]
    cache_path = Q1_CACHE.format(round=round_index, params=params_digest)
    cached: dict[str, float] = {}
    if eval_root.exists(cache_path):
        stored = eval_root.read_table(cache_path)
        cached = dict(zip(stored.column("grasp_id").to_pylist(), stored.column("q1").to_pylist()))
    ids = table.column("grasp_id").to_pylist()
    values = np.array([cached.get(g, np.nan) for g in ids])
    missing = np.flatnonzero(np.isnan(values))
    if len(missing):
        keys = list(zip(table.column("object_id").to_pylist(), table.column("scale_key").to_pylist()))
        poses = np.asarray(table.column("hand_pose").combine_chunks().flatten().to_numpy(), np.float64).reshape(len(ids), -1)
        for key in dict.fromkeys(keys[i] for i in missing):
            rows = [i for i in missing if keys[i] == key]
            sub = table.take(pa.array([rows[0]]))
            values[rows] = q1(poses[rows], batch_points(sub, "points")[0], batch_points(sub, "normals")[0], params,
                              hand=hand)
        cached.update(zip(ids, values.tolist()))
        eval_root.write_table_atomic(cache_path, pa.table({"grasp_id": list(cached), "q1": list(cached.values())}))
    return values


def table_of(table, q1_values: np.ndarray, hand: str = "shadow") -> dict:
    """The Table 1 columns of a set of labelled rows."""
    from ugg.conventions import POSE_JOINTS
    from ugg.hand.registry import get_hand
    from ugg.metrics.entropy import joint_angle_entropy

    n = table.num_rows
    if not n:
        return {key: None for key in TABLE_KEYS} | {"candidates": 0}
    poses = np.asarray(table.column("hand_pose").combine_chunks().flatten().to_numpy(), np.float64).reshape(n, -1)
    limits = get_hand(hand)
    entropy = joint_angle_entropy(poses[:, POSE_JOINTS], limits.joint_lower, limits.joint_upper)
    return {
        "success": float(np.mean(table.column("success").to_numpy(zero_copy_only=False))),
        "success_all6": float(np.mean(table.column("success_all6").to_numpy(zero_copy_only=False))),
        "q1": float(np.mean(q1_values)),
        "pen_mm": 1000.0 * float(np.mean(table.column("max_penetration_m").to_numpy())),
        "h_mean": entropy.mean_nats,
        "h_std": entropy.std_nats,
        "h_mean_bits": entropy.mean_bits,
        "h_std_bits": entropy.std_bits,
        "candidates": int(n),
    }


def _success_by(table, column: str) -> dict[str, float]:
    values = table.column(column).to_pylist()
    success = np.asarray(table.column("success").to_numpy(zero_copy_only=False), bool)
    out = {}
    for key in sorted(set(values)):
        mask = np.array([v == key for v in values])
        out[f"{key:g}" if isinstance(key, float) else str(key)] = float(success[mask].mean())
    return out


def compute_tables(eval_root: Root, request: EvalRequest, rows: list[BreakdownRow], sources, keep: int,
                   log: Callable[[str], None]):
    """``(tables, details)``: one table per breakdown row, and per row its per-object and per-scale success."""
    import pyarrow as pa

    from ugg.disc.scoring import top_n_per_group
    from workers.dataset import Dataset

    dataset = Dataset(eval_root)
    catalogue = dataset.catalogue(["object_id", "source"])
    uris = {s.uri for s in sources}
    object_ids = {oid for oid, src in zip(*(catalogue.column(c).to_pylist() for c in ("object_id", "source"))) if src in uris}
    tables, details = {}, {}
    last = None
    for row in rows:
        selected = requested_rows(dataset, row, request, object_ids)
        log(f"eval: Q1 of {selected.num_rows} {row.name} candidates")
        q1_values = q1_of_rows(eval_root, selected, row.round, request.q1, request.hand)
        tables[row.name] = table_of(selected, q1_values, request.hand)
        details[row.name] = {"per_object": _success_by(selected, "object_name"), "per_scale": _success_by(selected, "scale_key")}
        last = (selected, q1_values)
    if request.disc is not None and last is not None:
        selected, q1_values = last
        scores = selected.column("disc_score").to_numpy(zero_copy_only=False).astype(np.float64)
        if np.isnan(scores).any():
            raise BadInput("the scored round has rows without a disc_score")
        keys = list(zip(selected.column("object_id").to_pylist(), selected.column("scale_key").to_pylist()))
        kept = top_n_per_group(scores, keys, keep)
        chosen = selected.take(pa.array(kept))
        tables["disc"] = table_of(chosen, q1_values[kept], request.hand)
        details["disc"] = {"per_object": _success_by(chosen, "object_name"), "per_scale": _success_by(chosen, "scale_key")}
    return tables, details


# ------------------------------------------------------------------------------------------- identity


def _config_of(location: str) -> dict | None:
    """A checkpoint folder's config.json (local path or URI), or ``None`` when it has none."""
    import pyarrow.fs as pafs

    try:
        fs, base = pafs.FileSystem.from_uri(location) if "://" in location else (pafs.LocalFileSystem(), location)
        with fs.open_input_stream(f"{base.rstrip('/')}/config.json") as stream:
            return json.loads(stream.read())
    except (FileNotFoundError, OSError, ValueError):
        return None


def generator_checkpoint(spec: str) -> str | None:
    """The checkpoint folder a generator spec loads (``ugg[:DIR][,...]``), or ``None`` for one without."""
    from ugg.generators import parse_spec

    parsed = parse_spec(spec)[1]
    if parsed.name != "ugg":
        return None
    if parsed.directory:
        return parsed.directory
    from ugg.gen.generator import SHIPPED_CHECKPOINT

    return SHIPPED_CHECKPOINT


def training_objects(config: dict | None) -> set[str] | None:
    """The object ids a checkpoint trained on (``data_digests.split.train_objects``), ``None`` if unrecorded."""
    split = ((config or {}).get("data_digests") or {}).get("split") or {}
    return set(split["train_objects"]) if "train_objects" in split else None


def _document(request, rows, name, eval_root, tables, details, keep, sources) -> dict:
    from ugg.generators import describe_generator
    from workers.dataset import Dataset

    identity = describe_generator(request.generator, request.hand)
    gen_location = generator_checkpoint(request.generator)
    gen_trained = training_objects(_config_of(gen_location)) if gen_location else set()
    disc_identity, disc_trained = None, set()
    if request.disc is not None:
        from workers.scorers import describe_scorer, disc_location

        scorer = describe_scorer(request.disc, None, hand=request.hand)
        disc_identity = {"spec": request.disc, "weights_sha256": scorer.weights_sha256, "keep": keep}
        disc_trained = training_objects(_config_of(disc_location(request.disc)))
    catalogue = Dataset(eval_root).catalogue(["object_id", "source", "name"])
    uris = {s.uri for s in sources}
    objects = {oid: {"object_id": oid, "name": nm, "source": src}
               for oid, src, nm in zip(*(catalogue.column(c).to_pylist() for c in ("object_id", "source", "name")))
               if src in uris}
    # Held out = trained on by no checkpoint of the evaluation; unknown (None) when one does not record its objects.
    known = gen_trained is not None and disc_trained is not None
    trained = set().union(*(t for t in (gen_trained, disc_trained) if t))
    last = tables[rows[-1].name] if "disc" not in tables else tables["disc"]
    return {
        **last,
        "name": name,
        "breakdown": tables,
        "generator": {"spec": request.generator, "id": identity.id, "params": json.loads(identity.params_json),
                      # ugg-v3 and later record its weights hash in its params (``checkpoint``), not in the identity's field.
                      "checkpoint_sha256": identity.checkpoint_sha256 or json.loads(identity.params_json).get("checkpoint"),
                      "checkpoint": gen_location},
        "disc": disc_identity,
        "objects": sorted(objects.values(), key=lambda o: (o["name"], o["object_id"])),
        "objects_spec": request.objects,
        "scales": [scale_key(s) for s in request.scales],
        "candidates_per_object": request.candidates_per_object,
        "backend": request.backend,
        "protocol": request.protocol,
        "seed": request.seed,
        "q1_params": request.q1.__dict__,
        "held_out_objects": sorted(oid for oid in objects if oid not in trained) if known else None,
        "training_objects_recorded": {"generator": gen_trained is not None, "disc": disc_trained is not None}
        if request.disc is not None else {"generator": gen_trained is not None},
        "per_object": {k: v["per_object"] for k, v in details.items()},
        "per_scale": {k: v["per_scale"] for k, v in details.items()},
        "dataset": eval_root.public_uri,
        "rounds": {row.name: row.round for row in rows} | ({"disc": rows[-1].round} if "disc" in tables else {}),
    }


# ------------------------------------------------------------------------------------------- reports


def markdown_table(document: dict) -> str:
    """The breakdown as a Markdown table (rates in %, Q1, pen in mm, entropy in nats and bits)."""
    lines = [
        f"Evaluation `{document['name']}`: generator `{document['generator']['spec']}`"
        + (f", discriminator `{document['disc']['spec']}` keeps {document['disc']['keep']}" if document["disc"] else "")
        + f"; {len(document['objects'])} objects ({_held_out_text(document['held_out_objects'])}), scales "
        + ", ".join(f"{s:g}" for s in document["scales"]) + f", {document['candidates_per_object']} candidates each.",
        "",
        "| row | candidates | success | success_all6 | Q1 | pen (mm) | H mean (nats) | H std (nats) | H mean (bits) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for row, t in document["breakdown"].items():
        if not t["candidates"]:
            lines.append(f"| {row} | 0 | - | - | - | - | - | - | - |")
            continue
        lines.append(f"| {row} | {t['candidates']} | {100 * t['success']:.1f} % | {100 * t['success_all6']:.1f} % | "
                     f"{t['q1']:.3f} | {t['pen_mm']:.2f} | {t['h_mean']:.3f} | {t['h_std']:.3f} | {t['h_mean_bits']:.3f} |")
    return "\n".join(lines) + "\n"


def _held_out_text(held_out: list[str] | None) -> str:
    return "held out: unknown, a checkpoint does not record its objects" if held_out is None else f"{len(held_out)} held out"


def bar_chart(document: dict) -> bytes:
    """PNG bytes: success and success_all6, Q1 and entropy per breakdown row."""
    from ugg.plots import figure as new_figure
    from ugg.plots import png_bytes

    names = list(document["breakdown"])
    tables = [document["breakdown"][n] for n in names]
    value = lambda t, k, s=1.0: 0.0 if t[k] is None else s * t[k]  # noqa: E731
    figure = new_figure(10, 3.2)
    axes = figure.subplots(1, 3)
    x = np.arange(len(names))
    axes[0].bar(x - 0.2, [value(t, "success", 100) for t in tables], 0.4, label="success")
    axes[0].bar(x + 0.2, [value(t, "success_all6", 100) for t in tables], 0.4, label="all six")
    axes[0].set_ylabel("%")
    axes[0].set_ylim(0, 100)
    axes[0].legend(fontsize=8)
    axes[1].bar(x, [value(t, "q1") for t in tables], 0.6, color="tab:green")
    axes[1].set_ylabel("mean Q1")
    axes[2].bar(x, [value(t, "h_mean") for t in tables], 0.6, yerr=[value(t, "h_std") for t in tables], color="tab:purple")
    axes[2].set_ylabel("joint-angle entropy (nats)")
    for axis in axes:
        axis.set_xticks(x, names)
    figure.suptitle(f"eval {document['name']}: {document['generator']['spec']}", fontsize=9)
    figure.tight_layout()
    return png_bytes(figure)


def write_reports(root: Root, name: str, document: dict) -> None:
    """eval.json, eval.md and eval.png under ROOT/reports/eval-<name>/, each written atomically."""
    for kind, data in (("json", (json.dumps(document, indent=2, sort_keys=False) + "\n").encode()),
                       ("md", markdown_table(document).encode()), ("png", bar_chart(document))):
        root.write_bytes_atomic(EVAL_REPORT.format(name=name, kind=kind), data)


def report_paths(root_uri: str, name: str) -> dict[str, str]:
    root = Root.open(root_uri)
    return {kind: root.uri_of(EVAL_REPORT.format(name=name, kind=kind)) for kind in ("json", "md", "png")}
