"""The report in a real headless browser (Debian's Chromium): it loads with no console error, asks
for nothing beyond itself, and its 3D views render (screenshots that are not blank, in the label's colour)."""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np
import pytest

from orchestration.report_html import render_round_report
from tests.reports.browser import MISSING, HeadlessChromium, installed

pytestmark = pytest.mark.skipif(not installed(), reason=MISSING)

#: Every plotly graph has laid out and the 3D ones hold a WebGL canvas.
PLOTS_READY = ("(() => { const d = [...document.querySelectorAll('.js-plotly-plot')];"
               " return d.length > 0 && d.every(e => e._fullLayout && e.querySelector('canvas')) && d.length; })()")
TWO_FRAMES = "new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(true))))"


def rgb(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int64)


def is_blank(image: np.ndarray) -> bool:
    """A screenshot with (almost) one colour: fewer than 16 distinct colours or hardly any variation."""
    return len(np.unique(image.reshape(-1, 3), axis=0)) < 16 or float(image.std()) < 5.0


def share_of_label_colour(image: np.ndarray, success: bool) -> float:
    """Fraction of pixels in the shaded hue of a success (green) or failure (red) hand."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    mask = (g - np.maximum(r, b) > 40) if success else (r - np.maximum(g, b) > 60)
    return float(mask.mean())


def share_of_grey(image: np.ndarray) -> float:
    """Fraction of mid-grey pixels (the object's mesh; the white background and black text are not)."""
    spread = image.max(axis=-1) - image.min(axis=-1)
    return float(((spread < 12) & (image.mean(axis=-1) > 90) & (image.mean(axis=-1) < 215)).mean())


@pytest.fixture(scope="module")
def report_page(small_labelled_root, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("browser") / "round-0000.html"
    return render_round_report(small_labelled_root, 0, out, held_out_objects=["ball"], max_objects=3)


@pytest.fixture
def browser():
    with HeadlessChromium() as chromium:
        yield chromium


def test_report_loads_without_errors_and_its_3d_views_render(report_page, browser):
    browser.open(report_page.as_uri())
    figures = browser.wait_until(PLOTS_READY)
    assert figures == 3
    browser.evaluate(TWO_FRAMES, await_promise=True)

    assert browser.record.errors() == [], browser.stderr_tail()
    # Self-contained: the page itself and its inline data, nothing else.
    assert browser.record.requests[0] == report_page.as_uri()
    assert [u for u in browser.record.requests if not u.startswith(("file:", "data:"))] == []
    # Every inline PNG decoded.
    assert browser.evaluate("[...document.images].every(i => i.complete && i.naturalWidth > 0) && document.images.length") == 2

    first_labels = re.findall(r"<p>\d+ grasp\(s\): (\w+)", report_page.read_text())
    assert len(first_labels) == 3
    for number, label in enumerate(first_labels):
        image = rgb(browser.screenshot(f"#grasp3d-{number}"))
        assert image.shape[0] > 300 and image.shape[1] > 300
        assert not is_blank(image), f"3D view {number} is blank"
        assert share_of_label_colour(image, success=label == "success") > 0.005, f"view {number}: no {label} hand"
        assert share_of_grey(image) > 0.005, f"view {number}: no object"


def test_the_buttons_switch_grasps(report_page, browser):
    browser.open(report_page.as_uri())
    browser.wait_until(PLOTS_READY)
    browser.evaluate(TWO_FRAMES, await_promise=True)
    before = rgb(browser.screenshot("#grasp3d-0"))
    clicked = browser.evaluate(
        "(() => { const b = document.querySelectorAll('#grasp3d-0 .updatemenu-button'); if (b.length < 2) return 0;"
        " b[1].dispatchEvent(new MouseEvent('click', {bubbles: true})); return b.length; })()")
    assert clicked == 3
    browser.wait_until("(() => { const d = document.getElementById('grasp3d-0').data;"
                       " return d[1].visible === false && d[2].visible === true; })()")
    browser.evaluate(TWO_FRAMES, await_promise=True)
    after = rgb(browser.screenshot("#grasp3d-0"))
    assert not is_blank(after)
    assert np.abs(after - before).sum(axis=-1).astype(bool).mean() > 0.01  # another hand is drawn
    assert browser.record.errors() == []


def test_the_checks_can_fail(tmp_path, browser):
    """Negative controls: console errors, exceptions and network requests are seen; a blank element is blank."""
    page = tmp_path / "bad.html"
    page.write_text('<!DOCTYPE html><html><body><div id="empty" style="width:400px;height:300px;background:#fff"></div>'
                    '<img src="http://127.0.0.1:9/missing.png">'
                    '<script>console.error("boom"); throw new Error("bad page");</script></body></html>')
    browser.open(page.as_uri())
    errors = browser.record.errors()
    assert any("boom" in e for e in errors) and any("bad page" in e for e in errors)
    assert "http://127.0.0.1:9/missing.png" in browser.record.requests
    assert is_blank(rgb(browser.screenshot("#empty")))


SHIPPED_DISC = Path(__file__).resolve().parents[2] / "ugg" / "checkpoints" / "disc-default"


@pytest.fixture(scope="module")
def pages(small_labelled_root, tmp_path_factory) -> dict[str, Path]:
    """One page of each template, from the same labelled round: a round, an eval (two breakdown rows that
    disagree per scale) and a loop (two rounds, the second's AUC from 4 validation rows)."""
    from orchestration.report_html import render_report, round_tables
    from workers.dataset import Dataset

    folder = tmp_path_factory.mktemp("pages")
    tables = {"raw": {"success": 0.25, "candidates": 8}, "tta": {"success": 0.75, "candidates": 8}}
    per_row = {"per_scale": {"raw": {"0.1": 0.25}, "tta": {"0.1": 0.75}},
               "per_object": {"raw": {"ball": 0.0, "can": 0.5}, "tta": {"ball": 1.0, "can": 0.5}}}
    per_round = [{"round": 0, "success": 0.4, "success_train": 0.4, "disc_roc_auc": 0.8, "disc_rows": 400,
                  "disc_positive_rate": 0.5},
                 {"round": 1, "success": 0.5, "success_train": 0.5, "disc_roc_auc": 0.0, "disc_rows": 4,
                  "disc_positive_rate": 0.25}]
    return {
        "round": render_round_report(small_labelled_root, 0, folder / "round.html", held_out_objects=["ball"],
                                     max_objects=1),
        "eval": render_report(folder / "eval.html", "eval e", tables, small_labelled_root, [0], page="eval",
                              per_row=per_row, disc_dir=SHIPPED_DISC, held_out_objects=["ball"], max_objects=1),
        "loop": render_report(folder / "loop.html", "Loop l", round_tables(Dataset.open(str(small_labelled_root)), 0),
                              small_labelled_root, [0], page="loop", per_round=per_round, disc_dir=SHIPPED_DISC,
                              max_objects=1),
    }


@pytest.mark.parametrize("page, sections", [
    ("round", ["numbers", "per-scale", "per-object", "grasps-3d"]),
    ("eval", ["numbers", "per-scale", "per-object", "discriminator", "grasps-3d"]),
    ("loop", ["numbers", "per-round", "per-scale", "per-object", "discriminator", "grasps-3d"]),
])
def test_every_page_loads_and_shows_each_of_its_sections(pages, page, sections, browser, tmp_path):
    browser.open(pages[page].as_uri())
    assert browser.wait_until(PLOTS_READY) == 1
    browser.evaluate(TWO_FRAMES, await_promise=True)
    assert browser.record.errors() == [], browser.stderr_tail()
    assert browser.evaluate("[...document.images].every(i => i.complete && i.naturalWidth > 0)")
    shown = browser.evaluate("[...document.querySelectorAll('section[id]')].map(s => s.id)")
    assert [s for s in shown if s in sections] == sections
    for section in sections:
        shot = browser.screenshot(f"#{section}")
        (tmp_path / f"{page}-{section}.png").write_bytes(shot)  # kept under pytest's basetemp for a look
        assert not is_blank(rgb(shot)), f"{page} page: section {section} is blank"
    text = browser.evaluate("document.body.innerText")
    if page == "eval":  # each row charted on its own: the per-scale table holds both rows' own numbers
        assert browser.evaluate("document.querySelector('#per-scale th:nth-child(3)').innerText") == "tta"
        assert "25.0 %" in text and "75.0 %" in text
    if page == "loop":
        assert "success_train equals success in every round" in text
        assert "round 1's validation split of 4 rows" in text
