"""What a new user gets: a fresh ``git clone`` with nothing beside it (no ``../shared``), the CLI's
help and a tiny ``label`` round run from there, and documentation links that stay inside the
repository or go to public pages."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

CHECKOUT = Path(__file__).resolve().parents[1]

#: Markdown links and images: [text](target).
_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _documents(top: Path) -> list[Path]:
    return [top / "README.md", *sorted((top / "docs").glob("*.md")), top / "benchmarks" / "README.md"]


_MACHINE_PATH = re.compile(r"(?<![\w.:/])/(?:work|home|root|mnt)/")


def test_readme_and_docs_link_only_to_files_of_the_repository_or_public_pages():
    checked = 0
    for document in _documents(CHECKOUT):
        text = document.read_text()
        # No sibling data folder and no absolute machine folder (a path from the root of a machine).
        assert "../shared" not in text and not _MACHINE_PATH.search(text), document
        for target in _LINK.findall(text):
            checked += 1
            if target.startswith(("https://", "http://")) or target.startswith("#"):
                continue
            path = (document.parent / target.split("#", 1)[0]).resolve()
            assert path.exists(), f"{document.relative_to(CHECKOUT)} links to {target}, which is not in the repository"
            assert CHECKOUT in path.parents or path == CHECKOUT, f"{document}: {target} leaves the repository"
    assert checked >= 5  # the README points to the docs


@pytest.mark.slow
def test_a_fresh_clone_without_shared_data_runs_help_and_a_tiny_label_round(tmp_path):
    if not (CHECKOUT / ".git").exists():
        pytest.skip("not a git checkout")
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(CHECKOUT), str(clone)], check=True, timeout=120)
    assert not (tmp_path / "shared").exists()
    env = {key: value for key, value in os.environ.items() if key not in ("UGG_DEXGRASPNET_SAMPLE", "RAY_ADDRESS")}
    env["PYTHONPATH"] = str(clone)

    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "pipeline.cli", *args], capture_output=True, text=True,
                              cwd=clone, env=env, timeout=900)

    where = subprocess.run([sys.executable, "-c", "import pipeline.cli as c; print(c.__file__)"], capture_output=True,
                           text=True, cwd=clone, env=env, check=True).stdout.strip()
    assert Path(where).resolve().is_relative_to(clone.resolve()), where  # the clone's code, not the checkout's

    helped = cli("--help")
    assert helped.returncode == 0 and "label" in helped.stdout and "objects" in helped.stdout

    # A box rather than builtin:1: CoACD of the duck can exceed its 120 s budget on a loaded machine, and a
    # timed-out fallback is not cached (workers/decompose.py), so the round would quarantine the object.
    import trimesh

    meshes = tmp_path / "meshes"
    meshes.mkdir()
    trimesh.creation.box(extents=(1.0, 0.7, 0.5)).export(meshes / "box.obj")
    root = tmp_path / "data"
    tiny = ["label", "--root", str(root), "--objects", str(meshes), "--scales", "0.1", "--candidates-per-object", "2",
            "--generator", "seed:iterations=10", "--shards", "1", "--executor", "inline"]
    first = cli(*tiny)
    assert first.returncode == 0, first.stderr
    assert "Traceback" not in first.stderr and "Warning" not in first.stderr, first.stderr
    assert [p.name for p in (root / "rounds" / "round-0000").glob("part-*.parquet")] == [
        "part-0000-shard-00000-of-00001.parquet"
    ]
    assert json.loads((root / "reports" / "round-0000.json").read_text())["rows"] == 2

    again = cli(*tiny)
    assert again.returncode == 0, again.stderr
    [line] = again.stderr.splitlines()
    assert "nothing to do" in line and again.stdout == ""
