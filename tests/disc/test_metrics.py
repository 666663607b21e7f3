"""Metrics on inputs small enough to work out by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ugg.disc.metrics import (
    METRICS_FILE,
    THRESHOLD_PLOT,
    TOP_N_PLOT,
    accuracy,
    discriminator_metrics,
    expected_calibration_error,
    roc_auc,
    threshold_curve,
    top_n_curve,
    write_metrics_report,
)


def test_auc_of_perfect_reversed_and_one_class_rankings():
    labels = [0, 0, 1, 1]
    assert roc_auc(labels, [0.1, 0.2, 0.8, 0.9]) == 1.0
    assert roc_auc(labels, [0.9, 0.8, 0.2, 0.1]) == 0.0
    assert roc_auc(labels, [0.1, 0.8, 0.2, 0.9]) == 0.75
    assert roc_auc([1, 1], [0.3, 0.4]) is None


def test_accuracy_at_the_threshold():
    assert accuracy([0, 1, 1, 0], [0.2, 0.5, 0.4, 0.6]) == 0.5  # 0.5 counts as success


def test_ece_by_hand():
    # Bin [0.2, 0.3): probs 0.2, 0.2, labels 0, 1 -> |0.2 - 0.5| = 0.3, weight 2/4.
    # Bin [0.9, 1.0]: probs 0.9, 1.0, labels 1, 1 -> |0.95 - 1| = 0.05, weight 2/4.
    value = expected_calibration_error([0, 1, 1, 1], [0.2, 0.2, 0.9, 1.0], n_bins=10)
    assert value == pytest.approx(0.5 * 0.3 + 0.5 * 0.05)
    assert expected_calibration_error([1, 0], [1.0, 0.0]) == 0.0


def test_threshold_curve_by_hand():
    curve = threshold_curve([0, 1, 1, 0], [0.2, 0.6, 0.9, 0.7], thresholds=[0.0, 0.5, 0.8, 0.95])
    assert curve["kept"] == [4, 3, 1, 0]
    assert curve["success_rate"] == [0.5, pytest.approx(2 / 3), 1.0, None]
    assert curve["kept_fraction"] == [1.0, 0.75, 0.25, 0.0]


def test_top_n_curve_by_hand():
    labels = [1, 0, 0, 0, 1, 1]
    probabilities = [0.9, 0.8, 0.1, 0.3, 0.2, 0.7]
    groups = ["a", "a", "a", "b", "b", "b"]
    curve = top_n_curve(labels, probabilities, groups)
    assert curve["n"] == [1, 2, 3]
    # n=1 keeps rows 0 and 5 (both succeed); n=2 adds 1 and 3 (both fail); n=3 keeps all.
    assert curve["success_rate"] == [1.0, 0.5, 0.5]
    assert curve["kept"] == [2, 4, 6] and curve["groups"] == 2


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="0 or 1"):
        roc_auc([0, 2], [0.1, 0.2])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        roc_auc([0, 1], [0.1, 1.2])
    with pytest.raises(ValueError, match="same 1-D shape"):
        roc_auc([0, 1], [0.1])


def test_report_is_strict_json_with_both_plots(tmp_path):
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 2, 80)
    probabilities = np.clip(0.5 * labels + 0.5 * rng.random(80), 0, 1)
    groups = [f"object-{i % 8}" for i in range(80)]
    metrics = write_metrics_report(tmp_path, labels, probabilities, groups)
    text = (tmp_path / METRICS_FILE).read_text()
    assert json.loads(text) == metrics and "NaN" not in text
    assert metrics == discriminator_metrics(labels, probabilities, groups)
    assert metrics["roc_auc"] > 0.8 and metrics["rows"] == 80
    for name in (THRESHOLD_PLOT, TOP_N_PLOT):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # One class only: AUC is undefined and written as null, not NaN.
    single = write_metrics_report(tmp_path / "single", [1, 1, 1], [0.2, 0.5, 0.9])
    assert single["roc_auc"] is None and "top_n_curve" not in single
