"""Reports for people: one self-contained HTML page per round, eval or loop.

Each page is a Jinja2 template under ``orchestration/templates`` (``round.html``, ``eval.html``,
``loop.html``, extending ``base.html`` and made of the shared ``_*.html`` partials), rendered with
autoescaping from the data this module reads and draws; figures come from ``ugg.plots``.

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
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ugg.errors import BadInput, UnknownName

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


#: The pages, one template each under ``orchestration/templates``; a new page is one template and one entry.
PAGES = ("round", "eval", "loop")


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
    page: str = "round",
    facts: Mapping[str, Any] | None = None,
    per_row: Mapping[str, Mapping[str, Mapping[str, float]]] | None = None,
    name_roots: Sequence[str] = (),
    numbers_heading: str = "Numbers",
    max_objects: int = DEFAULT_MAX_OBJECTS,
    grasps_per_object: int = DEFAULT_GRASPS_PER_OBJECT,
    seed: int = 0,
) -> Path:
    """Write one self-contained HTML report to ``out_html`` from the template of ``page`` and return its path.

    ``tables``: row name -> {metric -> number}, shown as one table (e.g. eval's
    breakdown rows ``raw``/``tta``/``disc``). ``dataset_root`` and ``rounds``
    (``None``: all rounds) give the rows behind the per-scale and per-object
    success and the 3D views: at most ``max_objects`` objects, held-out ones
    first, with ``grasps_per_object`` grasps each, successes and failures
    mixed, drawn with ``seed`` (``dataset_root=None``: a page of the tables,
    per-round plot and discriminator only). ``per_row`` ({"per_scale"|"per_object":
    {row: {scale or object name: success}}}) charts each table row on its own instead
    of pooling the rounds' rows (eval). ``held_out_objects`` (object ids, or names
    of catalogued objects) are listed at the top and marked wherever objects
    appear. ``disc_dir`` is a discriminator checkpoint folder (its metrics,
    Fig. 8 curves and validation objects are shown, named from the catalogues
    of ``dataset_root`` and ``name_roots``); ``per_round`` a list of
    {round, success, success_all6, h_mean, h_std, ...} for the per-round
    plot. ``facts`` are short name/value lines shown under the title.
    """
    from workers.dataset import Dataset

    if page not in PAGES:
        raise BadInput(f"unknown report page {page!r}; known: {', '.join(PAGES)}")
    dataset = None if dataset_root is None else Dataset.open(str(dataset_root))
    chosen_rounds = None if rounds is None else [int(k) for k in rounds]
    names = {} if dataset is None else _object_names(dataset)
    held_out = _resolve_objects(held_out_objects, names)
    known_names = {**{k: v for uri in name_roots for k, v in _object_names(Dataset.open(uri)).items()}, **names}

    context: dict[str, Any] = {
        "title": title,
        "colours": {"success": SUCCESS_COLOUR, "failure": FAILURE_COLOUR, "held_out": HELD_OUT_COLOUR},
        "facts": _facts(dataset, chosen_rounds, facts),
        "held_out": [{"name": known_names.get(i, "(not catalogued)"), "id": i}
                     for i in sorted(held_out, key=lambda i: (known_names.get(i, "~"), i))],
        "numbers": _numbers(tables, numbers_heading),
        "per_round": _per_round(per_round) if per_round else None,
        "per_scale": None, "per_object": None, "views": None, "plotly_js": None,
        "disc": None if disc_dir is None else _disc(_local_disc_folder(disc_dir), known_names),
    }
    if per_row is not None:
        context["per_scale"] = _per_row_scale(per_row.get("per_scale") or {})
        context["per_object"] = _per_row_object(per_row.get("per_object") or {}, {names.get(i, i) for i in held_out})
    if dataset is not None:
        rows = _read_rows(dataset, chosen_rounds)
        if per_row is None:
            context["per_scale"] = _per_scale(rows)
            context["per_object"] = _per_object(rows, held_out)
        context["views"] = _grasp_views(dataset, chosen_rounds, rows, held_out, max_objects, grasps_per_object, seed)
        if context["views"]["blocks"]:
            from markupsafe import Markup
            from plotly.offline import get_plotlyjs

            # plotly's own bundle, inlined as plotly's to_html(include_plotlyjs=True) does: no network needed.
            context["plotly_js"] = Markup(get_plotlyjs())
    text = _templates().get_template(f"{page}.html").render(context)

    from workers.storage import is_uri, write_location

    # A local path or a store URI (a report under an object-store root lands in the store).
    write_location(out_html, (text.rstrip("\n") + "\n").encode())
    return out_html if is_uri(out_html) else Path(out_html)


def _templates():
    """The report templates, autoescaping every ``.html`` (a name or a spec with ``<`` stays text)."""
    from jinja2 import Environment, PackageLoader, StrictUndefined, select_autoescape

    return Environment(loader=PackageLoader("orchestration", "templates"), autoescape=select_autoescape(["html"]),
                       undefined=StrictUndefined, keep_trailing_newline=False)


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


# --------------------------------------------------------------------------- what the pages show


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
        return json.dumps(value, default=str)[:200]
    return str(value)


def _image(figure=None, data: bytes | None = None, alt: str = "plot") -> dict[str, str]:
    """An inline PNG for the ``png`` macro: a matplotlib figure (drawn here) or PNG bytes as they are."""
    if data is None:
        from ugg.plots import png_bytes

        data = png_bytes(figure)
    return {"alt": alt, "data": base64.b64encode(data).decode()}


def _facts(dataset: Dataset | None, rounds: Sequence[int] | None, facts: Mapping[str, Any] | None) -> list:
    shown = {}
    if dataset is not None:
        shown = {"dataset root": dataset.root.public_uri,
                 "rounds": "all" if rounds is None else ", ".join(map(str, rounds)) or "none"}
    return list((shown | dict(facts or {})).items())


def _numbers(tables: Mapping[str, Mapping[str, Any]], heading: str) -> dict[str, Any]:
    metrics: list[str] = []
    for values in tables.values():
        metrics.extend(m for m in values if m not in metrics)
    rows = [[row, *(_format(m, values.get(m)) for m in metrics)] for row, values in tables.items()]
    return {"heading": heading, "metrics": metrics, "rows": rows, "note": _auc_note(tables)}


#: Below this many validation rows of either class a ROC-AUC says little (one row can move it from 1 to 0).
FEW_ROWS_FOR_AUC = 10


def _auc_note(tables: Mapping[str, Mapping[str, Any]]) -> str | None:
    """Why a ROC-AUC on a tiny validation split reads 0.000 or 1.000, where the numbers hold one."""
    for values in tables.values():
        rows, rate, auc = values.get("rows"), values.get("positive_rate"), values.get("roc_auc")
        if _is_number(auc) and _is_number(rows) and _is_number(rate):
            return _few_rows_text(int(rows), float(rate), float(auc), "the validation split")
    return None


def _few_rows_text(rows: int, positive_rate: float, auc: float, where: str) -> str | None:
    positives = round(rows * positive_rate)
    if min(positives, rows - positives) >= FEW_ROWS_FOR_AUC:
        return None
    return (f"ROC-AUC {auc:.3f} comes from {where} of {rows} rows, {positives} successful and {rows - positives} "
            f"not: with fewer than {FEW_ROWS_FOR_AUC} of a class it says little (0.000 only means every successful "
            f"row scored below every failed one, which one or two rows can do).")


def _per_round(per_round: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Success (left axis, %) and entropy (right axis, with ±std bars) per round, and the values as a table.

    A success series equal to an earlier one in every round (``success_train`` without held-out objects)
    is not drawn over it; the page says which it stands for."""
    records = sorted(per_round, key=lambda r: r.get("round", 0))
    keys: list[str] = []
    for record in records:
        keys.extend(k for k in record if k not in keys)
    rounds = [r.get("round") for r in records]
    figure = _new_figure(6.5, 3.6)
    axes = figure.subplots()
    lines: dict[str, list] = {}  # first key of each distinct series -> its points
    same_as: dict[str, list[str]] = {}
    merged: list[str] = []
    for key in (k for k in keys if k.startswith("success")):
        points = [(k, 100 * r[key]) for k, r in zip(rounds, records) if _is_number(r.get(key))]
        same = next((other for other, seen in lines.items() if seen == points), None)
        if same is not None:
            same_as[same].append(key)
            merged.append(f"{key} equals {same} in every round, so it is drawn as {same}'s line.")
        elif points:
            lines[key], same_as[key] = points, [key]
    styles = [("o", "-"), ("s", "--"), ("^", ":"), ("v", "-.")]
    for number, (key, points) in enumerate(lines.items()):
        marker, line = styles[number % len(styles)]
        axes.plot(*zip(*points), marker=marker, linestyle=line, label=" = ".join(same_as[key]))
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
    notes = [note for r in records if _is_number(r.get("disc_roc_auc")) and _is_number(r.get("disc_rows"))
             and _is_number(r.get("disc_positive_rate"))
             for note in [_few_rows_text(int(r["disc_rows"]), float(r["disc_positive_rate"]), float(r["disc_roc_auc"]),
                                         f"round {r.get('round')}'s validation split")] if note]
    return {"image": _image(figure), "merged": " ".join(merged) or None, "header": ["round", *columns],
            "rows": [[_format("round", r.get("round")), *(_format(k, r.get(k)) for k in columns)] for r in records],
            "notes": notes}


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _new_figure(width: float, height: float):
    from ugg.plots import figure

    return figure(width, height)


def _per_scale(rows: _Rows) -> dict[str, Any]:
    import numpy as np

    if not len(rows.scale):
        return {"rows": []}
    scales, inverse = np.unique(rows.scale, return_inverse=True)
    counts = np.bincount(inverse)
    success = np.bincount(inverse, weights=rows.success) / counts
    all6 = np.bincount(inverse, weights=rows.success_all6) / counts
    figure = _grouped_bars([f"{s:g}" for s in scales], {"success": 100 * success, "success_all6": 100 * all6},
                           "object scale (m)", colours=[SUCCESS_COLOUR, "#17becf"])
    body = [[f"{s:g}", _format("rows", int(n)), _format("success", float(a)), _format("success_all6", float(b))]
            for s, n, a, b in zip(scales, counts, success, all6)]
    return {"image": _image(figure), "header": ["scale", "rows", "success", "success_all6"], "rows": body,
            "caption": None}


def _grouped_bars(groups: Sequence[str], series: Mapping[str, Sequence[float]], xlabel: str, colours=None):
    """Vertical bars, one group per label and one bar per series (success in %)."""
    import numpy as np

    figure = _new_figure(max(5.5, 0.6 + 0.45 * len(groups) * len(series)), 3.2)
    axes = figure.subplots()
    positions = np.arange(len(groups))
    width = 0.8 / max(1, len(series))
    for number, (label, values) in enumerate(series.items()):
        offset = (number - (len(series) - 1) / 2) * width
        colour = None if colours is None else colours[number % len(colours)]
        axes.bar(positions + offset, values, width=width, label=label, color=colour)
    axes.set_xticks(positions, list(groups), rotation=0 if len(groups) < 8 else 60, fontsize=8)
    axes.set_xlabel(xlabel)
    axes.set_ylabel("success (%)")
    axes.set_ylim(0, 100)
    axes.legend(fontsize=8)
    axes.grid(axis="y", alpha=0.3)
    figure.tight_layout()
    return figure


def _per_row_scale(per_scale: Mapping[str, Mapping[str, float]]) -> dict[str, Any]:
    """Success per scale of each breakdown row (raw, + TTA, + disc), as the eval's table counts them."""
    names = list(per_scale)
    scales = sorted({s for values in per_scale.values() for s in values}, key=float)
    if not scales:
        return {"rows": []}
    series = {name: [100 * per_scale[name].get(s, float("nan")) for s in scales] for name in names}
    body = [[s, *(_format("success", per_scale[name].get(s)) for name in names)] for s in scales]
    return {"image": _image(_grouped_bars(scales, series, "object scale (m)")), "header": ["scale", *names],
            "rows": body, "caption": f"success of each row of the table above ({', '.join(names)}), per scale."}


def _per_row_object(per_object: Mapping[str, Mapping[str, float]], held_out_names: set[str]) -> dict[str, Any]:
    """Success per object of each breakdown row; held-out objects (by name, as the eval records them) first."""
    names = list(per_object)
    objects = sorted({o for values in per_object.values() for o in values}, key=lambda o: (o not in held_out_names, o))
    if not objects:
        return {"rows": []}
    series = {name: [100 * per_object[name].get(o, float("nan")) for o in objects] for name in names}
    figure = _grouped_bars([f"{o}{' (held out)' if o in held_out_names else ''}" for o in objects], series, "object")
    rows = [{"name": o, "id": None, "held_out": o in held_out_names,
             "cells": [_format("success", per_object[name].get(o)) for name in names]} for o in objects]
    held = sum(o in held_out_names for o in objects)
    return {"image": _image(figure), "header": ["object", *names], "rows": rows,
            "caption": f"{len(objects)} objects, {held} held out, success of each row of the table above"}


def _per_object(rows: _Rows, held_out: frozenset[str]) -> dict[str, Any]:
    """Per-object success: a plot (bars, or a histogram when there are many objects) and a table; held-out marked."""
    import numpy as np

    if not len(rows.object_id):
        return {"rows": []}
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
        figure = _new_figure(6.5, 0.6 + 0.18 * len(objects))
        axes = figure.subplots()
        colours = [HELD_OUT_COLOUR if is_held_out[i] else OTHER_COLOUR for i in by_success]
        axes.barh(np.arange(len(objects)), 100 * success[by_success], color=colours)
        axes.set_yticks(np.arange(len(objects)), [f"{names[i]}{' (held out)' if is_held_out[i] else ''}"
                                                  for i in by_success], fontsize=7)
        axes.set_ylim(-0.7, len(objects) - 0.3)
        axes.set_xlim(0, 100)
        axes.set_xlabel("success (%)")
    else:
        figure = _new_figure(6.0, 3.2)
        axes = figure.subplots()
        bins = np.linspace(0, 100, 21)
        axes.hist([100 * success[~is_held_out], 100 * success[is_held_out]], bins=bins, stacked=True,
                  color=[OTHER_COLOUR, HELD_OUT_COLOUR], label=["other objects", "held out"])
        axes.set_xlabel("success per object (%)")
        axes.set_ylabel("objects")
        axes.legend(fontsize=8)
    axes.grid(axis="x", alpha=0.3)
    figure.tight_layout()
    table = [{"name": str(names[i]), "id": str(objects[i]), "held_out": bool(is_held_out[i]),
              "cells": [_format("rows", int(counts[i])), _format("success", float(success[i])),
                        _format("success_all6", float(all6[i])),
                        _format("pen", None if np.isnan(pen_mm[i]) else float(pen_mm[i]))]}
             for i in order]
    return {"image": _image(figure), "rows": table,
            "header": ["object", "object_id", "rows", "success", "success_all6", "mean pen (mm)"],
            "caption": f"{len(objects)} objects, {int(is_held_out.sum())} held out"}


# --------------------------------------------------------------------------- discriminator


def _local_disc_folder(disc_dir: str | os.PathLike) -> Path:
    """A discriminator folder to read: itself when local, else a cached copy of its report files."""
    from ugg.disc.metrics import METRICS_FILE, THRESHOLD_PLOT, TOP_N_PLOT
    from workers.storage import fetch_folder

    return fetch_folder(disc_dir, names=("config.json", METRICS_FILE, THRESHOLD_PLOT, TOP_N_PLOT))


def _disc(disc_dir: Path, names: Mapping[str, str]) -> dict[str, Any]:
    """A discriminator checkpoint: its validation numbers, Fig. 8 curves and the objects it never trained on."""
    from ugg.disc.metrics import METRICS_FILE, THRESHOLD_PLOT, TOP_N_PLOT, plot_curves

    config_path = disc_dir / "config.json"
    config = json.loads(config_path.read_text()) if config_path.is_file() else {}
    metrics_path = disc_dir / METRICS_FILE
    metrics = json.loads(metrics_path.read_text()) if metrics_path.is_file() else config.get("metrics") or {}
    if not config and not metrics:
        raise FileNotFoundError(f"{disc_dir}: no config.json or {METRICS_FILE}: not a discriminator checkpoint folder")
    missing = [name for name in (THRESHOLD_PLOT, TOP_N_PLOT) if not (disc_dir / name).is_file()]
    drawn: dict[str, bytes] = {}
    if missing and metrics:
        # The checkpoint folder has the metrics but not (all) the PNGs: draw them from the metrics the same way.
        import tempfile

        with tempfile.TemporaryDirectory(prefix="ugg-report-disc-") as scratch:
            for path in plot_curves(metrics, scratch):
                drawn[path.name] = path.read_bytes()
    images = []
    for name in (THRESHOLD_PLOT, TOP_N_PLOT):
        data = (disc_dir / name).read_bytes() if (disc_dir / name).is_file() else drawn.get(name)
        if data is not None:
            images.append(_image(data=data, alt=name))
    summary_keys = ("rows", "positive_rate", "roc_auc", "accuracy", "expected_calibration_error", "log_loss")
    data = config.get("data_digests") or {}
    facts = {"checkpoint": str(disc_dir), "label": data.get("label"), "rounds trained on": data.get("rounds"),
             "epochs": config.get("epochs_done")}
    validation = (data.get("split") or {}).get("validation_objects") or []
    entries = sorted(({"name": names.get(i), "id": i} for i in validation), key=lambda e: (e["name"] is None,
                                                                                          e["name"] or "", e["id"]))
    return {"facts": [(k, v) for k, v in facts.items() if v is not None],
            "metrics": [[k, _format(k, metrics.get(k))] for k in summary_keys],
            "note": _auc_note({"disc": metrics}), "images": images, "validation": entries,
            "unnamed": sum(e["name"] is None for e in entries)}


# --------------------------------------------------------------------------- 3D views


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


def _hand_template(hand):
    """The hand's collision primitives as one triangle mesh in primitive frames: (vertices, faces, primitive index)."""
    import numpy as np
    import trimesh

    from ugg.hand.geometry import primitives

    prims = primitives(hand, _cpu(), _float64())
    meshes = [p for p in hand.description.primitives if p.kind == "mesh"]
    vertices, faces, owner, offset = [], [], [], 0
    for g in range(len(prims.names)):
        if bool(prims.is_capsule[g]):
            mesh = trimesh.creation.capsule(height=2 * float(prims.half_length[g]), radius=float(prims.radius[g]),
                                            count=list(CAPSULE_SEGMENTS))
        elif bool(prims.is_mesh[g]):
            hull = meshes[g - (len(prims.names) - prims.n_meshes)]
            mesh = trimesh.Trimesh(hull.vertices, hull.faces, process=False)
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


def _hand_meshes(poses: np.ndarray, hand) -> tuple[np.ndarray, np.ndarray]:
    """World vertices (B, V, 3) of the hand's collision geometry at poses (B, hand.pose_dim), and the shared
    faces (F, 3). ``hand``: a registered hand or its id."""
    import torch

    from ugg.hand.geometry import primitive_frames, primitives
    from ugg.hand.kinematics import forward_kinematics
    from ugg.hand.registry import get_hand

    hand = get_hand(hand)
    template, faces, owner = _hand_template(hand)
    with torch.no_grad():
        frames = primitive_frames(forward_kinematics(hand, torch.as_tensor(poses, dtype=torch.float64)),
                                  primitives(hand, _cpu(), _float64()))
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
        raise UnknownName(f"object {object_id} at scale {scale:g} has no catalogue row in {dataset.root.public_uri}")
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
                 max_objects: int, per_object: int, seed: int) -> dict[str, Any]:
    """One interactive figure per object: the object and, one at a time (buttons), its sample grasps' hands."""
    import numpy as np
    import pyarrow.compute as pc

    picked = _pick_grasps(rows, held_out, max_objects, per_object, seed)
    total = len(set(rows.object_id[rows.ok].tolist()))
    views: dict[str, Any] = {"blocks": [], "objects": total, "per_object": per_object}
    if not picked:
        return views
    from markupsafe import Markup

    from ugg.hand.registry import DEFAULT_HAND

    wanted = sorted(str(rows.grasp_id[i]) for _, _, indices in picked for i in indices)
    poses_table = dataset.grasps(rounds, ["grasp_id", "hand_pose", "hand"], pc.field("grasp_id").isin(wanted))
    pose_of = {gid: np.asarray(pose, np.float64) for gid, pose in zip(poses_table.column("grasp_id").to_pylist(),
                                                                       poses_table.column("hand_pose").to_pylist())}
    # The rows' hand (null in shards of schema 1.0: the ShadowHand); the reader reads one hand's rounds.
    hand_of = dict(zip(poses_table.column("grasp_id").to_pylist(), poses_table.column("hand").to_pylist()))
    for number, (object_id, scale, indices) in enumerate(picked):
        hands, hand_faces = _hand_meshes(np.stack([pose_of[str(rows.grasp_id[i])] for i in indices]),
                                         hand=hand_of[str(rows.grasp_id[indices[0]])] or DEFAULT_HAND)
        figure = _grasp_figure(_object_geometry(dataset, object_id, scale),
                               [(rows, i, hand, hand_faces) for i, hand in zip(indices, hands)])
        div = figure.to_html(full_html=False, include_plotlyjs=False, div_id=f"grasp3d-{number}",
                             default_height="440px", default_width="100%",
                             config={"displaylogo": False, "responsive": True})
        views["blocks"].append({
            "name": str(rows.object_name[indices[0]]), "id": object_id, "held_out": object_id in held_out,
            "scale": f"{scale:g}", "labels": [("success" if rows.success[i] else "failure") for i in indices],
            "figure": Markup(div),  # plotly's own markup and script, built from numbers
        })
    return views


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
