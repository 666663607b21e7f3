"""Reports for people: one self-contained HTML page per round, eval or loop.

A page holds the numbers (the caller's tables), plots drawn with matplotlib
and inlined as base64 PNG (success and entropy per round, the discriminator's
Fig. 8 curves, success per scale and per object), and interactive 3D views of
sample grasps: the object's prepared mesh and the ShadowHand's collision
geometry at the row's ``hand_pose``, green where the grasp succeeded, red
where it failed. The 3D views are plotly figures with plotly's JavaScript
inlined once, so the page opens with no network. Every page says which
objects are held out, and marks them in the per-object table and plot.

Everything is read through the one dataset reader (``workers.dataset``); the
hand is ``ugg.hand``'s kinematics and primitives (the geometry the labels'
penetration is measured against). The page's bytes depend only on the inputs
(fixed figure ids, PNGs without a timestamp), and it is written atomically.

The heavy packages (numpy, pyarrow, matplotlib, plotly, torch) are imported
inside the functions, so importing this module from the CLI costs nothing.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

    from workers.dataset import Dataset

SUCCESS_COLOUR = "#2ca02c"
FAILURE_COLOUR = "#d62728"
OBJECT_COLOUR = "#8c8c8c"
HELD_OUT_COLOUR = "#ff7f0e"
OTHER_COLOUR = "#1f77b4"

#: Bounds of the 3D section: each object is one WebGL figure (browsers keep about 16 contexts
#: alive per page) and each grasp adds its hand's geometry to the page.
DEFAULT_MAX_OBJECTS = 6
DEFAULT_GRASPS_PER_OBJECT = 3
#: Above this many objects the per-object plot is a histogram instead of one bar per object.
MAX_OBJECT_BARS = 80
#: Triangles per capsule side (trimesh ``count``): enough to read a finger's shape, small in the page.
CAPSULE_SEGMENTS = (10, 8)
#: The object's mesh is shown as it is up to this many faces; larger meshes fall back to the convex parts or points.
MAX_OBJECT_FACES = 20_000

_GRASP_COLUMNS = ("grasp_id", "object_id", "object_name", "scale", "round", "success", "success_all6", "status",
                  "max_penetration_m")


# --------------------------------------------------------------------------- public API


def render_report(
    out_html: str | os.PathLike,
    title: str,
    tables: Mapping[str, Mapping[str, Any]],
    dataset_root: str | os.PathLike | None,
    rounds: Sequence[int] | None,
    held_out_objects: Sequence[str] = (),
    disc_dir: str | os.PathLike | None = None,
    per_round: Sequence[Mapping[str, Any]] | None = None,
    *,
    facts: Mapping[str, Any] | None = None,
    max_objects: int = DEFAULT_MAX_OBJECTS,
    grasps_per_object: int = DEFAULT_GRASPS_PER_OBJECT,
    seed: int = 0,
) -> Path:
    """Write one self-contained HTML report to ``out_html`` and return its path.

    ``tables``: row name -> {metric -> number}, shown as one table (e.g. eval's
    breakdown rows ``raw``/``tta``/``disc``). ``dataset_root`` and ``rounds``
    (``None``: all rounds) give the rows behind the per-scale and per-object
    success and the 3D views: at most ``max_objects`` objects, held-out ones
    first, with ``grasps_per_object`` grasps each, successes and failures
    mixed, drawn with ``seed`` (``dataset_root=None``: a page of the tables,
    per-round plot and discriminator only). ``held_out_objects`` (object ids, or names
    of catalogued objects) are listed at the top and marked wherever objects
    appear. ``disc_dir`` is a discriminator checkpoint folder (its metrics,
    Fig. 8 curves and validation objects are shown); ``per_round`` a list of
    {round, success, success_all6, h_mean, h_std, ...} for the per-round
    plot. ``facts`` are short name/value lines shown under the title.
    """
    from workers.dataset import Dataset

    dataset = None if dataset_root is None else Dataset.open(str(dataset_root))
    chosen_rounds = None if rounds is None else [int(k) for k in rounds]
    names = {} if dataset is None else _object_names(dataset)
    held_out = _resolve_objects(held_out_objects, names)

    sections = [
        _facts_section(dataset, chosen_rounds, facts),
        _held_out_section(held_out, names),
        _tables_section(tables),
    ]
    if per_round:
        sections.append(_per_round_section(per_round))
    if dataset is not None:
        rows = _read_rows(dataset, chosen_rounds)
        sections.append(_scale_section(rows))
        sections.append(_object_section(rows, held_out))
    if disc_dir is not None:
        sections.append(_disc_section(Path(disc_dir), names))
    views = _Views("", 0)
    if dataset is not None:
        views = _grasp_views(dataset, chosen_rounds, rows, held_out, max_objects, grasps_per_object, seed)
        sections.append(views.html)
    page = _page(title, sections, include_plotly=views.figures > 0)

    from ugg.models.checkpoint import atomic_write_bytes

    out = Path(out_html)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out, page.encode())
    return out


def round_tables(dataset: Dataset, round_index: int, held_out_objects: Sequence[str] = ()) -> dict[str, dict[str, Any]]:
    """The per-round numbers: rows, error rows, objects, success, success_all6 and penetration (mm),
    for all rows and, with held-out objects, for the held-out and the other objects apart.

    Success rates count every row (a row whose trial errored is a failure), as ``dataset info`` does;
    penetration is over the rows whose trial completed (``status == "ok"``)."""
    import numpy as np

    rows = _read_rows(dataset, [round_index])
    held_out = _resolve_objects(held_out_objects, _object_names(dataset))
    groups = {"all": np.ones(len(rows.object_id), bool)}
    if held_out:
        is_held_out = np.isin(rows.object_id, sorted(held_out))
        groups |= {"held out": is_held_out, "not held out": ~is_held_out}
    tables = {}
    for name, mask in groups.items():
        ok = mask & rows.ok
        pen_mm = 1000 * rows.penetration_m[ok]
        tables[name] = {
            "rows": int(mask.sum()),
            "error_rows": int((mask & ~rows.ok).sum()),
            "objects": len(set(rows.object_id[mask].tolist())),
            "success": _mean_or_none(rows.success[mask]),
            "success_all6": _mean_or_none(rows.success_all6[mask]),
            "pen_mm_mean": _mean_or_none(pen_mm),
            "pen_mm_max": float(pen_mm.max()) if len(pen_mm) else None,
        }
    return tables


def render_round_report(
    dataset_root: str | os.PathLike,
    round: int,
    out_html: str | os.PathLike,
    held_out_objects: Sequence[str] = (),
    **options: Any,
) -> Path:
    """The report of one labelled round: its inputs, :func:`round_tables`, plots and 3D views.

    ``options`` go to :func:`render_report` (``disc_dir``, ``max_objects``, ``grasps_per_object``, ``seed``)."""
    from schemas.layout import round_scope
    from workers.dataset import Dataset

    dataset = Dataset.open(str(dataset_root))
    manifest = dataset.manifest(round)  # FileNotFoundError naming the round when there is none
    inputs = manifest.inputs
    facts = {
        "round status": manifest.status,
        "generator": inputs.generator,
        "backend": inputs.backend,
        "protocol": inputs.protocol,
        "seed": inputs.seed,
        "parts": len(manifest.parts),
        "shards": sum(part.shards for part in manifest.parts),
        "quarantined (errors/)": dataset.errors(round_scope(round)).num_rows,
    }
    return render_report(
        out_html, f"Round {round}", round_tables(dataset, round, held_out_objects), dataset_root, [round],
        held_out_objects=held_out_objects, facts=facts, **options,
    )


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class _Rows:
    """The grasp columns the report needs, as numpy arrays (one entry per row)."""

    grasp_id: np.ndarray
    object_id: np.ndarray
    object_name: np.ndarray
    scale: np.ndarray
    success: np.ndarray
    success_all6: np.ndarray
    ok: np.ndarray
    penetration_m: np.ndarray


def _read_rows(dataset: Dataset, rounds: Sequence[int] | None) -> _Rows:
    import numpy as np

    table = dataset.grasps(rounds, _GRASP_COLUMNS)

    def column(name: str, dtype=None) -> np.ndarray:
        values = table.column(name).to_numpy(zero_copy_only=False)
        return values.astype(dtype) if dtype is not None else values

    from ugg.conventions import SCALE_KEY_DECIMALS

    return _Rows(
        grasp_id=column("grasp_id", str),
        object_id=column("object_id", str),
        object_name=column("object_name", str),
        scale=np.round(column("scale", np.float64), SCALE_KEY_DECIMALS),
        success=column("success", bool),
        success_all6=column("success_all6", bool),
        ok=column("status", str) == "ok",
        penetration_m=column("max_penetration_m", np.float64),
    )


def _object_names(dataset: Dataset) -> dict[str, str]:
    """object_id -> name from the catalogue (first name seen; names need not be unique)."""
    table = dataset.catalogue(["object_id", "name"])
    names: dict[str, str] = {}
    for object_id, name in zip(table.column("object_id").to_pylist(), table.column("name").to_pylist()):
        names.setdefault(object_id, name)
    return names


def _resolve_objects(entries: Sequence[str], names: Mapping[str, str]) -> frozenset[str]:
    """Object ids of ``entries``: an id stays an id; a catalogued name stands for every object of that name."""
    by_name: dict[str, list[str]] = {}
    for object_id, name in names.items():
        by_name.setdefault(name, []).append(object_id)
    resolved = set()
    for entry in entries:
        if entry in names or entry not in by_name:
            resolved.add(entry)
        else:
            resolved.update(by_name[entry])
    return frozenset(resolved)


def _mean_or_none(values: np.ndarray) -> float | None:
    return float(values.astype(float).mean()) if len(values) else None


# --------------------------------------------------------------------------- HTML pieces


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _format(metric: str, value: Any) -> str:
    """A number as a person reads it: rates (success…, …rate, …fraction in [0, 1]) as percent."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        rate_like = metric.startswith("success") or metric.endswith(("rate", "fraction"))
        if rate_like and 0.0 <= value <= 1.0:
            return f"{100 * value:.1f} %"
        return f"{value:.4g}"
    if isinstance(value, Mapping | list | tuple):
        return _e(json.dumps(value, default=str)[:200])
    return _e(value)


def _table(header: Sequence[str], body: Sequence[Sequence[str]], row_classes: Sequence[str] | None = None) -> str:
    """An HTML table of already escaped/format()ed cells."""
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    lines = []
    for index, cells in enumerate(body):
        css = f' class="{row_classes[index]}"' if row_classes and row_classes[index] else ""
        lines.append(f"<tr{css}>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    return f'<table><thead><tr>{head}</tr></thead><tbody>{"".join(lines)}</tbody></table>'


def _section(heading: str, body: str, section_id: str) -> str:
    return f'<section id="{section_id}"><h2>{_e(heading)}</h2>{body}</section>'


def _facts_section(dataset: Dataset | None, rounds: Sequence[int] | None, facts: Mapping[str, Any] | None) -> str:
    shown = {}
    if dataset is not None:
        shown = {"dataset root": dataset.root.uri,
                 "rounds": "all" if rounds is None else ", ".join(map(str, rounds)) or "none"}
    shown |= dict(facts or {})
    items = "".join(f"<dt>{_e(k)}</dt><dd>{_e(v)}</dd>" for k, v in shown.items())
    return f'<section id="facts"><dl class="facts">{items}</dl></section>'


def _held_out_section(held_out: frozenset[str], names: Mapping[str, str]) -> str:
    if not held_out:
        body = '<p class="held-out-list">No objects are held out: every object may have been used in training.</p>'
    else:
        entries = sorted(held_out, key=lambda i: (names.get(i, "~"), i))
        items = "".join(f'<li><span class="tag">held out</span> {_e(names.get(i, "(not catalogued)"))} '
                        f"<code>{_e(i)}</code></li>" for i in entries)
        body = (f"<p>{len(entries)} object(s) never enter training; their rows measure generalisation.</p>"
                f'<ul class="held-out-list">{items}</ul>')
    return _section("Held-out objects", body, "held-out")


def _tables_section(tables: Mapping[str, Mapping[str, Any]]) -> str:
    if not tables:
        return _section("Numbers", "<p>No numbers were given.</p>", "numbers")
    metrics: list[str] = []
    for values in tables.values():
        metrics.extend(m for m in values if m not in metrics)
    body = [[_e(row), *(_format(m, values.get(m)) for m in metrics)] for row, values in tables.items()]
    return _section("Numbers", _table(["", *metrics], body), "numbers")


def _png(figure) -> str:
    """A matplotlib figure as an inline <img> (PNG without a timestamp, so equal inputs give equal bytes)."""
    import io

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", metadata={"Software": None})
    return _png_bytes(buffer.getvalue())


def _png_bytes(data: bytes, alt: str = "plot") -> str:
    return f'<img alt="{_e(alt)}" src="data:image/png;base64,{base64.b64encode(data).decode()}">'


def _figure(width: float, height: float):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=100)


def _per_round_section(per_round: Sequence[Mapping[str, Any]]) -> str:
    """Success (left axis, %) and entropy (right axis, with ±std bars) per round, and the values as a table."""
    records = sorted(per_round, key=lambda r: r.get("round", 0))
    keys: list[str] = []
    for record in records:
        keys.extend(k for k in record if k not in keys)
    rounds = [r.get("round") for r in records]
    success_keys = [k for k in keys if k.startswith("success")]
    figure = _figure(6.5, 3.6)
    axes = figure.subplots()
    for key in success_keys:
        points = [(k, 100 * r[key]) for k, r in zip(rounds, records) if _is_number(r.get(key))]
        if points:
            axes.plot(*zip(*points), marker="o", label=key)
    axes.set_xlabel("round")
    axes.set_ylabel("success (%)")
    axes.grid(alpha=0.3)
    handles, labels = axes.get_legend_handles_labels()
    if "h_mean" in keys:
        entropy = axes.twinx()
        points = [(k, r["h_mean"], r.get("h_std") if _is_number(r.get("h_std")) else 0.0)
                  for k, r in zip(rounds, records) if _is_number(r.get("h_mean"))]
        if points:
            xs, ys, errors = zip(*points)
            entropy.errorbar(xs, ys, yerr=errors, marker="s", color="#9467bd", capsize=3, label="h_mean (± h_std)")
            entropy.set_ylabel("joint-angle entropy")
            more_handles, more_labels = entropy.get_legend_handles_labels()
            handles, labels = handles + more_handles, labels + more_labels
    if handles:
        axes.legend(handles, labels, loc="best", fontsize=8)
    axes.xaxis.get_major_locator().set_params(integer=True)
    figure.tight_layout()
    columns = [k for k in keys if k != "round"]
    table = _table(["round", *columns], [[_format("round", r.get("round")), *(_format(k, r.get(k)) for k in columns)]
                                         for r in records])
    return _section("Per round", _png(figure) + table, "per-round")


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _scale_section(rows: _Rows) -> str:
    import numpy as np

    if not len(rows.scale):
        return _section("Success per scale", "<p>No labelled rows.</p>", "per-scale")
    scales, inverse = np.unique(rows.scale, return_inverse=True)
    counts = np.bincount(inverse)
    success = np.bincount(inverse, weights=rows.success) / counts
    all6 = np.bincount(inverse, weights=rows.success_all6) / counts
    figure = _figure(5.5, 3.2)
    axes = figure.subplots()
    positions = np.arange(len(scales))
    axes.bar(positions - 0.2, 100 * success, width=0.4, label="success", color=SUCCESS_COLOUR)
    axes.bar(positions + 0.2, 100 * all6, width=0.4, label="success_all6", color="#17becf")
    axes.set_xticks(positions, [f"{s:g}" for s in scales])
    axes.set_xlabel("object scale (m)")
    axes.set_ylabel("success (%)")
    axes.set_ylim(0, 100)
    axes.legend(fontsize=8)
    axes.grid(axis="y", alpha=0.3)
    figure.tight_layout()
    body = [[f"{s:g}", _format("rows", int(n)), _format("success", float(a)), _format("success_all6", float(b))]
            for s, n, a, b in zip(scales, counts, success, all6)]
    return _section("Success per scale", _png(figure) + _table(["scale", "rows", "success", "success_all6"], body),
                    "per-scale")


def _object_section(rows: _Rows, held_out: frozenset[str]) -> str:
    """Per-object success: a plot (bars, or a histogram when there are many objects) and a table; held-out marked."""
    import numpy as np

    if not len(rows.object_id):
        return _section("Success per object", "<p>No labelled rows.</p>", "per-object")
    objects, first, inverse = np.unique(rows.object_id, return_index=True, return_inverse=True)
    counts = np.bincount(inverse)
    success = np.bincount(inverse, weights=rows.success) / counts
    all6 = np.bincount(inverse, weights=rows.success_all6) / counts
    ok_counts = np.bincount(inverse, weights=rows.ok)
    pen_sum = np.bincount(inverse, weights=np.where(rows.ok, rows.penetration_m, 0.0))
    pen_mm = np.divide(1000 * pen_sum, ok_counts, out=np.full(len(objects), np.nan), where=ok_counts > 0)
    names = rows.object_name[first]
    is_held_out = np.array([o in held_out for o in objects], bool)
    order = np.lexsort((objects, names, ~is_held_out))  # held-out objects first, then by name

    if len(objects) <= MAX_OBJECT_BARS:
        by_success = np.lexsort((names, success))
        figure = _figure(6.5, 0.6 + 0.18 * len(objects))
        axes = figure.subplots()
        colours = [HELD_OUT_COLOUR if is_held_out[i] else OTHER_COLOUR for i in by_success]
        axes.barh(np.arange(len(objects)), 100 * success[by_success], color=colours)
        axes.set_yticks(np.arange(len(objects)), [f"{names[i]}{' (held out)' if is_held_out[i] else ''}"
                                                  for i in by_success], fontsize=7)
        axes.set_ylim(-0.7, len(objects) - 0.3)
        axes.set_xlim(0, 100)
        axes.set_xlabel("success (%)")
    else:
        figure = _figure(6.0, 3.2)
        axes = figure.subplots()
        bins = np.linspace(0, 100, 21)
        axes.hist([100 * success[~is_held_out], 100 * success[is_held_out]], bins=bins, stacked=True,
                  color=[OTHER_COLOUR, HELD_OUT_COLOUR], label=["other objects", "held out"])
        axes.set_xlabel("success per object (%)")
        axes.set_ylabel("objects")
        axes.legend(fontsize=8)
    axes.grid(axis="x", alpha=0.3)
    figure.tight_layout()
    body = [[_e(names[i]) + (' <span class="tag">held out</span>' if is_held_out[i] else ""),
             f"<code>{_e(objects[i])}</code>", _format("rows", int(counts[i])), _format("success", float(success[i])),
             _format("success_all6", float(all6[i])), _format("pen", None if np.isnan(pen_mm[i]) else float(pen_mm[i]))]
            for i in order]
    classes = ["held-out" if is_held_out[i] else "" for i in order]
    caption = (f"<p>{len(objects)} objects, {int(is_held_out.sum())} held out "
               f'(<span class="swatch" style="background:{HELD_OUT_COLOUR}"></span> in the plot).</p>')
    table = _table(["object", "object_id", "rows", "success", "success_all6", "mean pen (mm)"], body, classes)
    return _section("Success per object", caption + _png(figure) + f'<div class="scroll">{table}</div>', "per-object")


# --------------------------------------------------------------------------- discriminator


def _disc_section(disc_dir: Path, names: Mapping[str, str]) -> str:
    """A discriminator checkpoint: its validation numbers, Fig. 8 curves and the objects it never trained on."""
    from ugg.disc.metrics import METRICS_FILE, THRESHOLD_PLOT, TOP_N_PLOT, plot_curves

    config_path = disc_dir / "config.json"
    config = json.loads(config_path.read_text()) if config_path.is_file() else {}
    metrics_path = disc_dir / METRICS_FILE
    metrics = json.loads(metrics_path.read_text()) if metrics_path.is_file() else config.get("metrics") or {}
    if not config and not metrics:
        raise FileNotFoundError(f"{disc_dir}: no config.json or {METRICS_FILE}: not a discriminator checkpoint folder")
    images = []
    missing = [name for name in (THRESHOLD_PLOT, TOP_N_PLOT) if not (disc_dir / name).is_file()]
    drawn: dict[str, bytes] = {}
    if missing and metrics:
        # The checkpoint folder has the metrics but not (all) the PNGs: draw them from the metrics the same way.
        import tempfile

        with tempfile.TemporaryDirectory(prefix="ugg-report-disc-") as scratch:
            for path in plot_curves(metrics, scratch):
                drawn[path.name] = path.read_bytes()
    for name in (THRESHOLD_PLOT, TOP_N_PLOT):
        data = (disc_dir / name).read_bytes() if (disc_dir / name).is_file() else drawn.get(name)
        if data is not None:
            images.append(_png_bytes(data, alt=name))
    summary_keys = ("rows", "positive_rate", "roc_auc", "accuracy", "expected_calibration_error", "log_loss")
    data = config.get("data_digests") or {}
    facts = {"checkpoint": str(disc_dir), "label": data.get("label"), "rounds trained on": data.get("rounds"),
             "epochs": config.get("epochs_done")}
    facts_html = "".join(f"<dt>{_e(k)}</dt><dd>{_e(v)}</dd>" for k, v in facts.items() if v is not None)
    numbers = _table(["validation metric", "value"], [[_e(k), _format(k, metrics.get(k))] for k in summary_keys])
    split = data.get("split") or {}
    validation = split.get("validation_objects") or []
    held = "".join(f"<li>{_e(names.get(i, '(not catalogued here)'))} <code>{_e(i)}</code></li>" for i in validation)
    held_html = (f"<h3>Objects held out of the discriminator's training ({len(validation)}, its validation split)</h3>"
                 f'<ul class="held-out-list disc-held-out">{held}</ul>' if validation else
                 "<p>The checkpoint records no validation split.</p>")
    body = (f'<dl class="facts">{facts_html}</dl>{numbers}<h3>Fig. 8: success of the kept candidates</h3>'
            f'<div class="row">{"".join(images) or "<p>No curves in the checkpoint.</p>"}</div>{held_html}')
    return _section("Discriminator", body, "discriminator")


# --------------------------------------------------------------------------- 3D views


@dataclass(frozen=True)
class _Views:
    html: str
    figures: int


def _pick_grasps(rows: _Rows, held_out: frozenset[str], max_objects: int, per_object: int,
                 seed: int) -> list[tuple[str, float, list[int]]]:
    """(object_id, scale, row indices) for the 3D views: held-out objects first, then by name; per
    object the scale with the most completed trials (one figure shows one object at one scale), and
    about half successes and half failures where both exist, drawn with a generator seeded by the object."""
    import numpy as np

    candidates = np.flatnonzero(rows.ok)
    name_of: dict[str, str] = {}
    for object_id, name in zip(rows.object_id[candidates].tolist(), rows.object_name[candidates].tolist()):
        name_of.setdefault(object_id, name)
    objects = sorted(name_of, key=lambda o: (o not in held_out, name_of[o], o))
    picked = []
    for object_id in objects[:max_objects]:
        mine = candidates[rows.object_id[candidates] == object_id]
        scales, counts = np.unique(rows.scale[mine], return_counts=True)
        scale = float(scales[np.argmax(counts)])
        mine = mine[rows.scale[mine] == scale]
        rng = np.random.default_rng([seed, int(object_id.encode().hex()[:15], 16)])
        good, bad = mine[rows.success[mine]], mine[~rows.success[mine]]
        want_good = min(len(good), max(per_object - len(bad), (per_object + 1) // 2))
        chosen = [*rng.permutation(good)[:want_good], *rng.permutation(bad)[:per_object - want_good]]
        picked.append((object_id, scale, sorted(int(i) for i in chosen)))
    return picked


def _hand_template():
    """The hand's collision primitives as one triangle mesh in primitive frames: (vertices, faces, primitive index)."""
    import numpy as np
    import trimesh

    from ugg.hand.geometry import primitives

    prims = primitives(_cpu(), _float64())
    vertices, faces, owner, offset = [], [], [], 0
    for g in range(len(prims.names)):
        if bool(prims.is_capsule[g]):
            mesh = trimesh.creation.capsule(height=2 * float(prims.half_length[g]), radius=float(prims.radius[g]),
                                            count=list(CAPSULE_SEGMENTS))
        else:
            mesh = trimesh.creation.box(extents=2 * prims.half_extent[g].numpy())
        vertices.append(np.asarray(mesh.vertices))
        faces.append(np.asarray(mesh.faces) + offset)
        owner.append(np.full(len(mesh.vertices), g))
        offset += len(mesh.vertices)
    return np.concatenate(vertices), np.concatenate(faces), np.concatenate(owner)


def _cpu():
    import torch

    return torch.device("cpu")


def _float64():
    import torch

    return torch.float64


def _hand_meshes(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World vertices (B, V, 3) of the hand's collision geometry at poses (B, 31), and the shared faces (F, 3)."""
    import torch

    from ugg.hand.geometry import primitive_frames, primitives
    from ugg.hand.kinematics import forward_kinematics

    template, faces, owner = _hand_template()
    with torch.no_grad():
        frames = primitive_frames(forward_kinematics(torch.as_tensor(poses, dtype=torch.float64)),
                                  primitives(_cpu(), _float64()))
        rotation = frames.rotation[:, owner]  # (B, V, 3, 3)
        translation = frames.translation[:, owner]
        placed = (rotation @ torch.as_tensor(template)[None, :, :, None]).squeeze(-1) + translation
    return placed.numpy(), faces


def _object_geometry(dataset: Dataset, object_id: str, scale: float):
    """('mesh', vertices, faces) of the prepared mesh at ``scale``, else of its convex parts, else ('points', points)."""
    import numpy as np
    import pyarrow.compute as pc

    from ugg.conventions import SCALE_KEY_DECIMALS
    from workers.catalogue import load_mesh_npz
    from workers.dataset import points_of, scale_key_array
    from workers.decompose import load_parts

    table = dataset.catalogue(["object_id", "scale", "mesh_ref", "parts_ref", "points"], pc.field("object_id") == object_id)
    keys = scale_key_array(table.column("scale")).to_numpy()
    matches = np.flatnonzero(keys == round(scale, SCALE_KEY_DECIMALS))
    if not len(matches):
        raise KeyError(f"object {object_id} at scale {scale:g} has no catalogue row in {dataset.root.uri}")
    row = int(matches[0])
    try:
        vertices, faces = load_mesh_npz(dataset.root, table.column("mesh_ref")[row].as_py())
        if len(faces) <= MAX_OBJECT_FACES:
            return "mesh", np.asarray(vertices) * scale, np.asarray(faces)
    except (OSError, ValueError, KeyError):
        pass  # a mesh cache entry that is gone or unreadable: the parts, then the points, still show the object
    try:
        parts = load_parts(dataset.root, table.column("parts_ref")[row].as_py())
        offsets = np.cumsum([0, *(len(v) for v, _ in parts)])
        return ("mesh", np.concatenate([v for v, _ in parts]) * scale,
                np.concatenate([f + o for (_, f), o in zip(parts, offsets)]))
    except (OSError, ValueError):
        return "points", points_of(table, row)


def _grasp_views(dataset: Dataset, rounds: Sequence[int] | None, rows: _Rows, held_out: frozenset[str],
                 max_objects: int, per_object: int, seed: int) -> _Views:
    """One interactive figure per object: the object and, one at a time (buttons), its sample grasps' hands."""
    import numpy as np
    import pyarrow.compute as pc

    picked = _pick_grasps(rows, held_out, max_objects, per_object, seed)
    if not picked:
        return _Views(_section("Sample grasps in 3D", "<p>No completed trials to show.</p>", "grasps-3d"), 0)
    wanted = sorted(str(rows.grasp_id[i]) for _, _, indices in picked for i in indices)
    poses_table = dataset.grasps(rounds, ["grasp_id", "hand_pose"], pc.field("grasp_id").isin(wanted))
    pose_of = {gid: np.asarray(pose, np.float64) for gid, pose in zip(poses_table.column("grasp_id").to_pylist(),
                                                                       poses_table.column("hand_pose").to_pylist())}
    blocks = []
    for number, (object_id, scale, indices) in enumerate(picked):
        hands, hand_faces = _hand_meshes(np.stack([pose_of[str(rows.grasp_id[i])] for i in indices]))
        figure = _grasp_figure(_object_geometry(dataset, object_id, scale),
                               [(rows, i, hand, hand_faces) for i, hand in zip(indices, hands)])
        div = figure.to_html(full_html=False, include_plotlyjs=False, div_id=f"grasp3d-{number}",
                             default_height="440px", default_width="100%",
                             config={"displaylogo": False, "responsive": True})
        tag = ' <span class="tag">held out</span>' if object_id in held_out else ""
        labels = ", ".join(("success" if rows.success[i] else "failure") for i in indices)
        name = str(rows.object_name[indices[0]])
        blocks.append(f'<div class="view"><h3>{_e(name)}{tag} <code>{_e(object_id)}</code> at scale {scale:g}</h3>'
                      f"<p>{len(indices)} grasp(s): {labels}.</p>{div}</div>")
    shown = len(picked)
    total = len(set(rows.object_id[rows.ok].tolist()))
    intro = (f"<p>{shown} of {total} objects, up to {per_object} grasps each (held-out objects first). The hand is "
             f"its collision geometry at the row's <code>hand_pose</code> (before the squeeze), "
             f'<span style="color:{SUCCESS_COLOUR}">green</span> where the grasp succeeded, '
             f'<span style="color:{FAILURE_COLOUR}">red</span> where it failed; the buttons switch grasps. '
             f"Drag to turn, scroll to zoom; hover a hand for its <code>grasp_id</code> "
             f"(<code>ugg-pipeline replay --grasp-id ID</code> re-runs its trial).</p>")
    return _Views(_section("Sample grasps in 3D", intro + f'<div class="views">{"".join(blocks)}</div>', "grasps-3d"),
                  shown)


def _compact_indices(faces: np.ndarray) -> np.ndarray:
    """Triangle indices in the narrowest unsigned type (plotly writes them as typed arrays: uint16 halves the bytes)."""
    import numpy as np

    return faces.astype(np.uint16 if faces.max(initial=0) < 2**16 else np.uint32)


def _grasp_figure(geometry, hands):
    """A plotly figure: the object (mesh or points) and one Mesh3d hand per grasp, the first visible."""
    import numpy as np
    import plotly.graph_objects as go

    traces = []
    if geometry[0] == "mesh":
        _, vertices, faces = geometry
        v, f = vertices.astype(np.float32), _compact_indices(faces)
        traces.append(go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2], color=OBJECT_COLOUR,
                                opacity=0.55, flatshading=True, name="object", hoverinfo="skip"))
    else:
        points = geometry[1].astype(np.float32)
        traces.append(go.Scatter3d(x=points[:, 0], y=points[:, 1], z=points[:, 2], mode="markers",
                                   marker={"size": 2, "color": OBJECT_COLOUR}, name="object points", hoverinfo="skip"))
    labels = []
    for number, (rows, index, vertices, faces) in enumerate(hands):
        succeeded = bool(rows.success[index])
        label = (f"{number + 1}: {'success' if succeeded else 'failure'}, "
                 f"pen {1000 * float(rows.penetration_m[index]):.1f} mm"
                 f"{', all six' if rows.success_all6[index] else ''}")
        labels.append(label)
        v, f = vertices.astype(np.float32), _compact_indices(faces)
        traces.append(go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2],
                                color=SUCCESS_COLOUR if succeeded else FAILURE_COLOUR, flatshading=True,
                                name=f"grasp {label}", hovertext=str(rows.grasp_id[index]), hoverinfo="text",
                                visible=number == 0))
    buttons = [{"label": label, "method": "restyle",
                "args": [{"visible": [True, *(j == number for j in range(len(hands)))]}]}
               for number, label in enumerate(labels)]
    axis = {"showbackground": False, "showticklabels": False, "title": {"text": ""}, "showgrid": False,
            "zeroline": False, "showspikes": False}
    figure = go.Figure(traces)
    figure.update_layout(
        margin={"l": 0, "r": 0, "t": 30, "b": 0}, showlegend=False, paper_bgcolor="white",
        modebar={"orientation": "v"},
        scene={"aspectmode": "data", "xaxis": axis, "yaxis": axis, "zaxis": axis},
        updatemenus=[{"type": "buttons", "direction": "right", "x": 0, "y": 1.0, "xanchor": "left", "yanchor": "bottom",
                      "showactive": True, "buttons": buttons, "font": {"size": 10}, "pad": {"t": 0, "b": 0}}]
        if len(buttons) > 1 else [],
    )
    return figure


# --------------------------------------------------------------------------- page

_CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1200px; color: #222; padding: 0 1em; }
h1 { margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ddd; padding-bottom: 0.2em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.92em; }
th, td { border: 1px solid #ddd; padding: 0.25em 0.6em; text-align: right; }
th { background: #f4f4f4; } td:first-child, th:first-child { text-align: left; }
tr.held-out td { background: #fff3e6; }
.tag { background: #ff7f0e; color: white; border-radius: 3px; padding: 0 0.35em; font-size: 0.8em; }
.swatch { display: inline-block; width: 0.9em; height: 0.9em; vertical-align: middle; }
dl.facts { display: grid; grid-template-columns: max-content auto; gap: 0.15em 1em; }
dl.facts dt { font-weight: 600; } dl.facts dd { margin: 0; font-family: monospace; }
.scroll { max-height: 28em; overflow-y: auto; display: inline-block; }
.row { display: flex; flex-wrap: wrap; gap: 1em; }
.views { display: grid; grid-template-columns: repeat(auto-fill, minmax(520px, 1fr)); gap: 1em; }
.view { border: 1px solid #ddd; border-radius: 4px; padding: 0 0.6em; }
.view h3 { font-size: 1em; margin: 0.6em 0 0.2em; } .view p { margin: 0.2em 0; font-size: 0.88em; }
img { max-width: 100%; }
"""


def _page(title: str, sections: Sequence[str], include_plotly: bool) -> str:
    script = ""
    if include_plotly:
        from plotly.offline import get_plotlyjs

        # plotly's own bundle, inlined as plotly's to_html(include_plotlyjs=True) does: no network needed.
        script = f'<script type="text/javascript">{get_plotlyjs()}</script>'
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{_e(title)}</title>'
            f'<meta name="viewport" content="width=device-width, initial-scale=1"><style>{_CSS}</style>{script}</head>'
            f'<body><h1>{_e(title)}</h1>{"".join(sections)}</body></html>\n')
