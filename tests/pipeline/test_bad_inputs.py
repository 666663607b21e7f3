"""Every bad input of every command: exit 2, one ``error:`` line naming the argument as written,
nothing else on stdout or stderr, no Ray started, nothing created.

The command runs in a small wrapper process around ``pipeline.cli.main`` that reports, after the
command, whether Ray (or torch) was imported, which temp folders were made (the embedded Ray's is
``ugg-ray-*``) and which processes are still below it; stdout and stderr are the command's own.
Speed is measured in ``benchmarks/bench_first_error.py``, not asserted here.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

_WRAPPER = r"""
import json, os, sys, tempfile
made = []
_mkdtemp = tempfile.mkdtemp
def _recording_mkdtemp(*args, **kwargs):
    made.append(kwargs.get("prefix") or (args[1] if len(args) > 1 else ""))
    return _mkdtemp(*args, **kwargs)
tempfile.mkdtemp = _recording_mkdtemp
from pipeline.cli import main
code = 0
try:
    main(sys.argv[1:])
except SystemExit as exc:
    code = exc.code
from tests.conftest import descendants
report = {
    "code": code,
    "imported": sorted(m for m in ("ray", "torch", "sapien", "pybullet", "coacd") if m in sys.modules),
    "temp_dirs": [p for p in made if p],
    "children": [cmd for _pid, cmd in descendants(os.getpid())],
}
with open(os.environ["UGG_TEST_REPORT"], "w") as out:
    json.dump(report, out)
"""


def run_wrapped(args: list[str], tmp_path: Path) -> tuple[subprocess.CompletedProcess, dict]:
    report_file = tmp_path.parent / f"{tmp_path.name}-report.json"
    result = subprocess.run(
        [sys.executable, "-c", _WRAPPER, *args], capture_output=True, text=True, timeout=120,
        env={**os.environ, "UGG_TEST_REPORT": str(report_file)},
    )
    report = json.loads(report_file.read_text())
    report_file.unlink()
    return result, report


@pytest.fixture
def places(tmp_path) -> dict[str, Path]:
    """A root that does not exist yet, an existing empty folder and a plain file."""
    (tmp_path / "existing").mkdir()
    (tmp_path / "plain-file").write_text("not a folder\n")
    return {"new": tmp_path / "new-root", "existing": tmp_path / "existing", "file": tmp_path / "plain-file"}


#: (command line with {new}, {existing}, {file} placeholders, the argument the error must name).
BAD_INPUTS = [
    (["objects", "add", "{file}", "--root", "{new}"], "SOURCE"),
    (["objects", "add", "nowhere/at/all", "--root", "{new}"], "SOURCE"),
    (["objects", "add", "builtin:0", "--root", "{new}"], "SOURCE"),
    (["objects", "add", "dexgraspnet:{new}/meshdata", "--root", "{new}"], "SOURCE"),
    (["objects", "add", "builtin:1", "--root", "{file}"], "--root"),
    (["objects", "add", "builtin:1", "--root", "{new}", "--scales", "0.1,big"], "--scales"),
    (["objects", "add", "builtin:1", "--root", "{new}", "--scales", "2"], "--scales"),
    (["objects", "add", "builtin:1", "--root", "{new}", "--coacd-timeout", "0"], "--coacd-timeout"),
    (["objects", "add", "builtin:1", "--root", "{new}", "--workers", "0"], "--workers"),
    (["objects", "add", "builtin:1", "--root", "nosuch://bucket/x"], "--root"),
    (["objects", "add", "builtin:1"], "--root"),
    (["label", "--root", "{new}", "--objects", "/nonexistent/meshes"], "--objects"),
    (["label", "--root", "{new}", "--objects", "{file}"], "--objects"),
    (["label", "--root", "{new}", "--generator", "nosuch"], "--generator"),
    (["label", "--root", "{new}", "--generator", "seed:iterations=abc"], "--generator"),
    (["label", "--root", "{new}", "--generator", "seed:optimizer.restarts=0"], "--generator"),
    (["label", "--root", "{new}", "--generator", "dexgraspnet:{new}/nowhere"], "--generator"),
    (["label", "--root", "{new}", "--backend", "nosuch"], "--backend"),
    (["label", "--root", "{new}", "--protocol", "nosuch"], "--protocol"),
    (["label", "--root", "{new}", "--shards", "0"], "--shards"),
    (["label", "--root", "{new}", "--candidates-per-object", "0"], "--candidates-per-object"),
    (["label", "--root", "{new}", "--scales", "0.1,-1"], "--scales"),
    (["label", "--root", "{new}", "--record-mcap", "2"], "--record-mcap"),
    (["label", "--root", "{file}"], "--root"),
    (["label", "--root", "{new}", "--no-such-option"], "--no-such-option"),
    (["loop", "--root", "{new}", "--objects", "/nonexistent/meshes", "--rounds", "1"], "--objects"),
    (["loop", "--root", "{new}", "--objects", "builtin:2", "--rounds", "0"], "--rounds"),
    (["loop", "--root", "{new}", "--objects", "builtin:2", "--rounds", "1", "--held-out", "nosuch"], "--held-out"),
    (["loop", "--root", "{new}", "--objects", "builtin:2", "--rounds", "1", "--held-out", "duck",
      "--held-out-fraction", "0.5"], "--held-out"),
    (["loop", "--root", "{new}", "--objects", "builtin:2", "--rounds", "1", "--keep", "5"], "--keep"),
    (["loop", "--root", "{new}", "--objects", "builtin:2", "--rounds", "1", "--name", "../elsewhere"], "--name"),
    (["eval", "--root", "{new}", "--objects", "builtin:1"], "--generator"),
    (["eval", "--root", "{new}", "--generator", "seed", "--objects", "builtin:1", "--keep", "3"], "--keep"),
    (["eval", "--root", "{new}", "--generator", "seed", "--objects", "builtin:1", "--name", "../up"], "--name"),
    (["eval", "--root", "{file}", "--generator", "seed", "--objects", "builtin:1"], "--root"),
    (["objects", "list", "--root", "{new}"], "--root"),
    (["dataset", "info", "--root", "{new}"], "--root"),
    (["dataset", "info", "--root", "{file}"], "--root"),
    (["replay", "--root", "{new}", "--grasp-id", "x", "--out", "{existing}/x.mcap"], "--root"),
    (["replay", "--root", "{existing}", "--grasp-id", "x", "--out", "{existing}/x.mcap", "--backend", "nosuch"], "--backend"),
    (["replay", "--root", "{existing}", "--grasp-id", "x", "--out", "{existing}/x.mcap", "--direction", "up"], "--direction"),
    (["no-such-command"], "no-such-command"),
]


@pytest.mark.parametrize("args, named", BAD_INPUTS, ids=[" ".join(a) for a, _ in BAD_INPUTS])
def test_bad_input_exits_2_with_one_error_line_before_ray_and_creates_nothing(args, named, places, tmp_path):
    before = sorted(p.name for p in tmp_path.iterdir())
    result, report = run_wrapped([a.format(**places) for a in args], tmp_path)

    assert report["code"] == 2, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert named in lines[0], lines[0]
    assert result.stdout == ""
    if named == "SOURCE":  # the positional argument, which the user did not write as an option
        assert "--objects" not in lines[0]
    assert report["imported"] == [], report
    assert not any(prefix.startswith("ugg-ray") for prefix in report["temp_dirs"]), report
    assert report["children"] == [], report
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    assert not places["new"].exists()


def test_the_positional_source_is_named_as_such_and_the_option_as_such(places, tmp_path):
    """The same bad path, as ``objects add``'s SOURCE and as ``label``'s --objects."""
    added, _ = run_wrapped(["objects", "add", str(places["file"]), "--root", str(places["new"])], tmp_path)
    labelled, _ = run_wrapped(["label", "--objects", str(places["file"]), "--root", str(places["new"])], tmp_path)
    assert "'SOURCE'" in added.stderr and "--objects" not in added.stderr
    assert "'--objects'" in labelled.stderr
    assert added.stderr.split(": ", 2)[2] == labelled.stderr.split(": ", 2)[2]


def test_a_damaged_file_under_root_is_an_internal_error_not_bad_input(small_labelled_root, tmp_path):
    """Exit 2 promises bad input; a manifest that fails its schema is ROOT's damage: exit 1, one line, --debug hint."""
    import shutil

    from tests.conftest import run_cli

    root = tmp_path / "root"
    shutil.copytree(small_labelled_root, root)
    manifest = root / "rounds" / "round-0000" / "_manifest.json"
    document = json.loads(manifest.read_text())
    document["status"] = 17  # not a status
    manifest.write_text(json.dumps(document))
    damaged = run_cli("dataset", "info", "--root", str(root), check=False)
    lines = damaged.stderr.strip().splitlines()
    assert damaged.returncode == 1, damaged.stderr
    assert len(lines) == 1 and lines[0].startswith("error: internal error: ") and "--debug" in lines[0]
    # The same root with a bad argument is bad input: exit 2, no "internal" in the line.
    bad = run_cli("train-disc", "--root", str(small_labelled_root), "--rounds", "7", "--out", str(tmp_path / "x"), check=False)
    assert bad.returncode == 2 and "internal" not in bad.stderr and "no round 7" in bad.stderr
