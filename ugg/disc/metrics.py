"""Validation metrics of a discriminator: ROC-AUC, accuracy, calibration and the paper's Fig. 8 curves.

Fig. 8 (§4.4): the success rate of the candidates kept (left) when keeping
those whose probability reaches a threshold, (right) when keeping the top n of
the m per object. Everything comes back as a JSON-able dict (no NaN: undefined
values are ``None``) and :func:`plot_curves` draws both panels as PNG files.
"""

from __future__ import annotations

import math
import os
from collections.abc import Hashable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.metrics import log_loss, roc_auc_score

from ugg.disc.scoring import top_n_per_group
from ugg.errors import BadInput
from ugg.files import atomic_write_bytes
from ugg.models.checkpoint import canonical_json

#: Probability thresholds of the left panel of Fig. 8.
DEFAULT_THRESHOLDS: tuple[float, ...] = tuple(round(0.05 * step, 2) for step in range(20))
METRICS_FILE = "metrics.json"
THRESHOLD_PLOT = "success_vs_threshold.png"
TOP_N_PLOT = "success_vs_top_n.png"


def _checked(labels: Sequence[int] | np.ndarray, probabilities: Sequence[float] | np.ndarray):
    labels = np.asarray(labels)
    probabilities = np.asarray(probabilities, dtype=np.float64)
    if labels.shape != probabilities.shape or labels.ndim != 1:
        raise BadInput(f"labels {labels.shape} and probabilities {probabilities.shape} must be the same 1-D shape")
    if not np.isin(labels, (0, 1)).all():
        raise BadInput("labels must be 0 or 1")
    if np.isnan(probabilities).any() or (probabilities < 0).any() or (probabilities > 1).any():
        raise BadInput("probabilities must lie in [0, 1]")
    return labels.astype(np.int64), probabilities


def _rate(values: np.ndarray) -> float | None:
    return float(values.mean()) if len(values) else None


def roc_auc(labels, probabilities) -> float | None:
    """ROC-AUC (sklearn), or ``None`` where it is undefined (only one class present)."""
    labels, probabilities = _checked(labels, probabilities)
    if len(np.unique(labels)) < 2:
        return None
    return float(roc_auc_score(labels, probabilities))


def accuracy(labels, probabilities, threshold: float = 0.5) -> float | None:
    """Fraction of rows where ``probability >= threshold`` agrees with the label."""
    labels, probabilities = _checked(labels, probabilities)
    return _rate(((probabilities >= threshold).astype(np.int64) == labels).astype(np.float64))


def expected_calibration_error(labels, probabilities, n_bins: int = 10) -> float | None:
    """ECE of the success probability: over ``n_bins`` equal-width bins, the row-weighted
    mean gap between the bin's mean probability and its success rate."""
    labels, probabilities = _checked(labels, probabilities)
    if not len(labels):
        return None
    # Bin b holds [b/n, (b+1)/n); a probability of exactly 1 goes to the last bin.
    bins = np.minimum((probabilities * n_bins).astype(np.int64), n_bins - 1)
    total = 0.0
    for b in range(n_bins):
        in_bin = bins == b
        if in_bin.any():
            total += in_bin.sum() * abs(probabilities[in_bin].mean() - labels[in_bin].mean())
    return float(total / len(labels))


def threshold_curve(labels, probabilities, thresholds: Sequence[float] = DEFAULT_THRESHOLDS) -> dict[str, list]:
    """Fig. 8 left: for each threshold, how many rows have ``probability >= threshold`` and their success rate."""
    labels, probabilities = _checked(labels, probabilities)
    kept = [int((probabilities >= t).sum()) for t in thresholds]
    return {
        "threshold": [float(t) for t in thresholds],
        "kept": kept,
        "kept_fraction": [k / len(labels) if len(labels) else None for k in kept],
        "success_rate": [_rate(labels[probabilities >= t]) for t in thresholds],
    }


def top_n_curve(labels, probabilities, group_keys: Sequence[Hashable], n_values: Sequence[int] | None = None):
    """Fig. 8 right: for each n, the success rate of the top n per group (ties to the lower index).

    ``n_values`` defaults to 1 … the largest group size, where the last value
    keeps everything (the unfiltered success rate).
    """
    labels, probabilities = _checked(labels, probabilities)
    if len(group_keys) != len(labels):
        raise BadInput(f"{len(group_keys)} group keys for {len(labels)} rows")
    sizes: dict[Hashable, int] = {}
    for key in group_keys:
        sizes[key] = sizes.get(key, 0) + 1
    if n_values is None:
        n_values = range(1, max(sizes.values(), default=0) + 1)
    kept_rows = [top_n_per_group(probabilities, group_keys, n) for n in n_values]
    return {
        "n": [int(n) for n in n_values],
        "kept": [len(rows) for rows in kept_rows],
        "success_rate": [_rate(labels[rows]) for rows in kept_rows],
        "groups": len(sizes),
        "group_size_min": min(sizes.values(), default=0),
        "group_size_max": max(sizes.values(), default=0),
    }


def discriminator_metrics(
    labels, probabilities, group_keys: Sequence[Hashable] | None = None, *, n_bins: int = 10
) -> dict[str, Any]:
    """All validation numbers in one JSON-able dict (``top_n`` only with group keys)."""
    labels, probabilities = _checked(labels, probabilities)
    clipped = np.clip(probabilities, 1e-7, 1 - 1e-7)
    metrics: dict[str, Any] = {
        "rows": len(labels),
        "positive_rate": _rate(labels.astype(np.float64)),
        "roc_auc": roc_auc(labels, probabilities),
        "accuracy": accuracy(labels, probabilities),
        "expected_calibration_error": expected_calibration_error(labels, probabilities, n_bins),
        "ece_bins": n_bins,
        "log_loss": float(log_loss(labels, clipped, labels=[0, 1])) if len(labels) else None,
        "threshold_curve": threshold_curve(labels, probabilities),
    }
    if group_keys is not None:
        metrics["top_n_curve"] = top_n_curve(labels, probabilities, group_keys)
    return metrics


def plot_curves(metrics: dict[str, Any], directory: str | os.PathLike) -> list[Path]:
    """Draw Fig. 8's panels from :func:`discriminator_metrics` output as PNGs in ``directory``; returns their paths."""
    from ugg.plots import figure as new_figure
    from ugg.plots import png_bytes

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    panels = [
        (THRESHOLD_PLOT, metrics.get("threshold_curve"), "threshold", "probability threshold"),
        (TOP_N_PLOT, metrics.get("top_n_curve"), "n", "n kept of m per object"),
    ]
    for name, curve, x_key, x_label in panels:
        if curve is None:
            continue
        points = [(x, y) for x, y in zip(curve[x_key], curve["success_rate"]) if y is not None]
        figure = new_figure(4.5, 3.5)
        axes = figure.subplots()
        axes.plot([x for x, _ in points], [100 * y for _, y in points], marker="o", markersize=3)
        axes.set_xlabel(x_label)
        axes.set_ylabel("success rate of kept (%)")
        auc = metrics.get("roc_auc")
        axes.set_title(f"ROC-AUC {auc:.3f}" if auc is not None and math.isfinite(auc) else "ROC-AUC undefined")
        axes.grid(alpha=0.3)
        figure.tight_layout()
        path = directory / name
        atomic_write_bytes(path, png_bytes(figure))
        written.append(path)
    return written


def write_metrics_report(
    directory: str | os.PathLike, labels, probabilities, group_keys: Sequence[Hashable] | None = None
) -> dict[str, Any]:
    """Compute :func:`discriminator_metrics`, write ``metrics.json`` (atomic) and the PNGs; returns the metrics."""
    metrics = discriminator_metrics(labels, probabilities, group_keys)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(directory / METRICS_FILE, canonical_json(metrics))
    plot_curves(metrics, directory)
    return metrics
