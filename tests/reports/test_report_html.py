"""The HTML report's content, read back from the page: numbers, held-out objects, plots, 3D views, bytes."""

from __future__ import annotations

import base64
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest

from orchestration.report_html import render_report, render_round_report, round_tables
from tests.conftest import run_cli
from workers.dataset import Dataset
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

SHIPPED_DISC = Path(__file__).resolve().parents[2] / "ugg" / "checkpoints" / "disc-default"


def _ids_by_name(root: Path) -> dict[str, str]:
    table = Dataset.open(str(root)).catalogue(["object_id", "name"])
    return dict(zip(table.column("name").to_pylist(), table.column("object_id").to_pylist()))


def _inline_pngs(page: str) -> list[bytes]:
    return [base64.b64decode(data) for data in re.findall(r'<img alt="[^"]*" src="data:image/png;base64,([^"]+)">', page)]


@pytest.fixture(scope="module")
def round_page(small_labelled_root, tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("report") / "round-0000.html"
    render_round_report(small_labelled_root, 0, out, held_out_objects=["ball"])
    return out, out.read_text()


def test_round_numbers_match_the_dataset_reader(small_labelled_root):
    dataset = Dataset.open(str(small_labelled_root))
    info = dataset.info()["rounds"][0]
    ball = _ids_by_name(small_labelled_root)["ball"]
    tables = round_tables(dataset, 0, held_out_objects=[ball])

    assert tables["all"]["rows"] == info["rows"] == 12
    assert tables["all"]["success"] == pytest.approx(info["success_rate"])
    assert tables["all"]["success_all6"] == pytest.approx(info["success_all6_rate"])
    assert tables["all"]["objects"] == info["objects"] == 4
    assert tables["held out"]["rows"] + tables["not held out"]["rows"] == 12
    assert (tables["held out"]["objects"], tables["not held out"]["objects"]) == (1, 3)
    rows = dataset.grasps([0], ["object_id", "max_penetration_m", "status"], pc.field("status") == "ok")
    pen = 1000 * rows.column("max_penetration_m").to_numpy()
    assert tables["all"]["pen_mm_mean"] == pytest.approx(float(pen.mean()), rel=1e-6)
    is_ball = np.asarray(rows.column("object_id").to_pylist()) == ball
    assert tables["held out"]["pen_mm_max"] == pytest.approx(float(pen[is_ball].max()), rel=1e-6)


def test_round_page_is_self_contained_and_names_the_held_out_objects(small_labelled_root, round_page):
    _, page = round_page
    ball = _ids_by_name(small_labelled_root)["ball"]
    # Nothing is fetched: no external script, stylesheet or image; plotly's bundle is inline.
    assert not re.search(r"<script[^>]+src=", page)
    assert not re.search(r"<link[^>]+href=", page)
    assert not re.search(r'<img[^>]+src="(?!data:)', page)
    assert page.count("<script") >= 2 and "Plotly.newPlot" in page
    # The held-out list names the object (given by name, resolved to its id), and the per-object table marks it.
    held_out = re.search(r'<ul class="held-out-list">(.*?)</ul>', page, re.S).group(1)
    assert ball in held_out and "ball" in held_out and held_out.count("<li>") == 1
    marked = re.findall(r'<tr class="held-out"><td>([^<]*)', page)
    assert [name.strip() for name in marked] == ["ball"]
    # Plots: success per scale and per object, as PNGs that decode.
    pngs = _inline_pngs(page)
    assert len(pngs) == 2 and all(p.startswith(b"\x89PNG\r\n\x1a\n") for p in pngs)
    # Facts of the round's manifest.
    inputs = Dataset.open(str(small_labelled_root)).manifest(0).inputs
    facts = re.search(r'<dl class="facts">(.*?)</dl>', page, re.S).group(1)
    for value in (inputs.generator, inputs.backend, inputs.protocol):
        assert f"<dd>{value}</dd>" in facts


def test_3d_views_are_bounded_and_show_held_out_objects_first(small_labelled_root, tmp_path):
    ids = _ids_by_name(small_labelled_root)
    out = render_report(tmp_path / "r.html", "bounded", {}, small_labelled_root, [0], held_out_objects=[ids["pill"]],
                        max_objects=2, grasps_per_object=2)
    page = out.read_text()
    assert re.findall(r'id="(grasp3d-\d+)"', page) == ["grasp3d-0", "grasp3d-1"]
    headings = re.findall(r'<div class="view"><h3>([^<]+)', page)
    assert headings[0].strip() == "pill"  # held out first, then by name: ball
    assert headings[1].strip() == "ball"
    # Two hand traces per figure (one per grasp) beside the object.
    starts = [m.end() for m in re.finditer(r'Plotly\.newPlot\(\s*"grasp3d-\d+",\s*', page)]
    assert len(starts) == 2
    for start in starts:
        traces, _ = json.JSONDecoder().raw_decode(page, start)
        assert [t["type"] for t in traces] == ["mesh3d"] * 3
        assert [t["visible"] for t in traces[1:]] == [True, False]  # the first grasp shows; buttons switch


def test_hand_geometry_lies_on_the_hand_models_surface(small_labelled_root):
    """The drawn hand is ugg.hand's collision geometry at the row's pose: each vertex on its own primitive's surface."""
    import torch

    from orchestration.report_html import _hand_meshes, _hand_template
    from ugg.hand import primitive_signed_distances

    poses = Dataset.open(str(small_labelled_root)).grasps([0], ["hand_pose"]).column("hand_pose").to_pylist()[:3]
    poses = np.asarray(poses, np.float64)
    vertices, faces = _hand_meshes(poses, SHADOW)
    _, _, owner = _hand_template(SHADOW)
    assert vertices.shape == (3, len(owner), 3) and faces.max() < len(owner)
    assert len(set(owner.tolist())) == 18  # every collision primitive is drawn
    distances = primitive_signed_distances(SHADOW, torch.as_tensor(poses), torch.as_tensor(vertices)).numpy()  # (B, V, G)
    own = np.take_along_axis(distances, owner[None, :, None].repeat(3, 0), axis=2)[..., 0]
    assert np.abs(own).max() < 1e-9
    # A different pose moves the vertices: the pose is really used.
    assert np.abs(vertices[0] - vertices[1]).max() > 0.01


def test_tables_per_round_and_disc_checkpoint(small_labelled_root, tmp_path):
    disc = tmp_path / "disc"
    shutil.copytree(SHIPPED_DISC, disc)
    from ugg.disc.metrics import plot_curves

    metrics = json.loads((disc / "metrics.json").read_text())
    written = {p.name: p.read_bytes() for p in plot_curves(metrics, disc)}
    tables = {"raw": {"success": 0.436, "success_all6": 0.2, "q1": 0.041, "pen_mm": 1.4, "h_mean": 3.9, "h_std": 0.2},
              "tta": {"success": 0.641, "q1": 0.05}, "disc": {"success": 0.727, "n": 128}}
    per_round = [{"round": 1, "success": 0.5, "success_all6": 0.3, "h_mean": 4.0, "h_std": 0.1},
                 {"round": 2, "success": 0.6, "success_all6": 0.35, "h_mean": 3.9, "h_std": 0.1}]
    page = render_report(tmp_path / "eval.html", "eval <seed>", tables, small_labelled_root, None,
                         disc_dir=disc, per_round=per_round).read_text()
    assert "<title>eval &lt;seed&gt;</title>" in page
    numbers = re.search(r'<section id="numbers">(.*?)</section>', page, re.S).group(1)
    assert "43.6 %" in numbers and "64.1 %" in numbers and "72.7 %" in numbers and "0.041" in numbers
    assert numbers.count("<tr>") == 4  # header + raw, tta, disc
    # The disc's own PNGs are inlined byte for byte; then per round, per scale and per object.
    pngs = _inline_pngs(page)
    assert len(pngs) == 5
    assert written["success_vs_threshold.png"] in pngs and written["success_vs_top_n.png"] in pngs
    # The objects the discriminator never trained on are listed.
    validation = json.loads((disc / "config.json").read_text())["data_digests"]["split"]["validation_objects"]
    listed = re.search(r'<ul class="held-out-list disc-held-out">(.*?)</ul>', page, re.S).group(1)
    assert len(validation) > 0 and all(object_id in listed for object_id in validation)
    # No held-out list given: the page says so rather than staying silent.
    assert "No objects are held out" in page


def test_disc_curves_are_drawn_when_the_checkpoint_has_only_metrics(small_labelled_root, tmp_path):
    assert not (SHIPPED_DISC / "success_vs_threshold.png").exists()
    page = render_report(tmp_path / "r.html", "r", {}, small_labelled_root, [], disc_dir=SHIPPED_DISC).read_text()
    assert len(_inline_pngs(page)) == 2  # the two Fig. 8 panels (no rows: no per-scale/object plots)
    assert "No labelled rows" in page and "Plotly.newPlot" not in page
    assert len(page) < 200_000  # without 3D views, plotly's 4.8 MB bundle stays out


def test_same_inputs_give_the_same_bytes(small_labelled_root, round_page, tmp_path):
    again = render_round_report(small_labelled_root, 0, tmp_path / "again.html", held_out_objects=["ball"])
    assert again.read_bytes() == round_page[0].read_bytes()


def test_report_command(small_labelled_root, tmp_path):
    out = tmp_path / "cli.html"
    result = run_cli("report", "--root", str(small_labelled_root), "--round", "0", "--out", str(out),
                     "--held-out", "can", "--objects-shown", "1")
    assert f"wrote {out}" in result.stderr
    page = out.read_text()
    assert re.findall(r'id="(grasp3d-\d+)"', page) == ["grasp3d-0"]
    assert _ids_by_name(small_labelled_root)["can"] in re.search(r'<ul class="held-out-list">(.*?)</ul>', page, re.S).group(1)

    missing = run_cli("report", "--root", str(small_labelled_root), "--round", "7", "--out", str(tmp_path / "x.html"),
                      check=False)
    assert missing.returncode == 2
    assert missing.stderr.strip().splitlines()[-1].startswith("error: ") and "round-0007" in missing.stderr
    assert not (tmp_path / "x.html").exists()


def test_a_page_without_a_dataset_has_the_numbers_and_the_held_out_list(tmp_path):
    page = render_report(tmp_path / "no-data.html", "loop summary", {"raw": {"success": 0.5}}, None, None,
                         held_out_objects=["0123456789abcdef"],
                         per_round=[{"round": 0, "success": 0.4}, {"round": 1, "success": 0.5}]).read_text()
    assert "50.0 %" in page and "0123456789abcdef" in page and "(not catalogued)" in page
    assert len(_inline_pngs(page)) == 1  # the per-round plot
    assert 'id="per-object"' not in page and "Plotly.newPlot" not in page


def test_the_eval_page_charts_each_row_as_its_table_counts_it(small_labelled_root, tmp_path):
    tables = {"raw": {"success": 0.25, "candidates": 8}, "tta": {"success": 0.75, "candidates": 8}}
    per_row = {"per_scale": {"raw": {"0.08": 0.0, "0.1": 0.5}, "tta": {"0.08": 0.5, "0.1": 1.0}},
               "per_object": {"raw": {"ball": 0.25, "can": 0.25}, "tta": {"ball": 1.0, "can": 0.5}}}
    ids = _ids_by_name(small_labelled_root)
    page = render_report(tmp_path / "eval.html", "eval e", tables, small_labelled_root, [0], page="eval",
                         per_row=per_row, held_out_objects=[ids["ball"]], max_objects=0).read_text()
    scale = re.search(r'<section id="per-scale">(.*?)</section>', page, re.S).group(1)
    assert "<th>scale</th><th>raw</th><th>tta</th>" in scale
    assert "<tr><td>0.1</td><td>50.0 %</td><td>100.0 %</td></tr>" in scale  # not the two rounds pooled (75 %)
    objects = re.search(r'<section id="per-object">(.*?)</section>', page, re.S).group(1)
    assert re.search(r'<tr class="held-out"><td>ball <span class="tag">held out</span></td><td>25.0 %</td><td>100.0 %</td>',
                     objects)
    assert len(_inline_pngs(page)) == 2


def test_the_loop_page_has_numbers_merges_equal_lines_and_explains_a_tiny_auc(tmp_path):
    per_round = [{"round": 0, "success": 0.4, "success_train": 0.4, "disc_roc_auc": 0.0, "disc_rows": 4,
                  "disc_positive_rate": 0.25},
                 {"round": 1, "success": 0.5, "success_train": 0.5, "disc_roc_auc": 0.9, "disc_rows": 400,
                  "disc_positive_rate": 0.5}]
    page = render_report(tmp_path / "loop.html", "Loop l", {"all": {"rows": 12, "success": 0.5}}, None, None,
                         per_round=per_round, page="loop", numbers_heading="Numbers of the latest round").read_text()
    numbers = re.search(r'<section id="numbers">(.*?)</section>', page, re.S).group(1)
    assert "Numbers of the latest round" in numbers and "<td>all</td><td>12</td><td>50.0 %</td>" in numbers
    assert "success_train equals success in every round" in page
    notes = re.findall(r'<p class="note">(ROC-AUC[^<]*)</p>', page)
    assert len(notes) == 1 and "round 0&#39;s validation split of 4 rows, 1 successful and 3 not" in notes[0]


def test_pages_escape_what_they_are_given_and_refuse_an_unknown_page(tmp_path):
    page = render_report(tmp_path / "x.html", "<b>x</b>", {"<i>row</i>": {"success": 0.5}}, None, None,
                         facts={"generator": "ugg:<dir>"}).read_text()
    assert "<b>x</b>" not in page and "&lt;b&gt;x&lt;/b&gt;" in page and "&lt;i&gt;row&lt;/i&gt;" in page
    assert "<dd>ugg:&lt;dir&gt;</dd>" in page
    with pytest.raises(ValueError, match="known: round, eval, loop"):
        render_report(tmp_path / "y.html", "y", {}, None, None, page="summary")
    assert not (tmp_path / "y.html").exists()


def test_disc_objects_outside_the_page_s_catalogues_are_said_to_be_so(small_labelled_root, tmp_path):
    page = render_report(tmp_path / "d.html", "d", {}, small_labelled_root, [], disc_dir=SHIPPED_DISC).read_text()
    validation = json.loads((SHIPPED_DISC / "config.json").read_text())["data_digests"]["split"]["validation_objects"]
    names = _ids_by_name(small_labelled_root).values()
    unnamed = [i for i in validation if i not in names]
    assert unnamed and f"{len(unnamed)} of them are in none of this page's catalogues" in page
    assert "(not catalogued here)" not in page
