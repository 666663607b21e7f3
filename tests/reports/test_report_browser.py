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
