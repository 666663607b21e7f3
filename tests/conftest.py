"""Shared fixtures: real catalogues built once per session, and CLI runners."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import psutil
import pytest

# Tests run from a checkout: where the variable is unset, use the development machines' copy beside
# it (relative to this checkout, no machine path), before any module reads the variable.
_BESIDE = Path(__file__).resolve().parents[2] / "shared" / "data" / "dexgraspnet-sample"
if "UGG_DEXGRASPNET_SAMPLE" not in os.environ and _BESIDE.is_dir():
    os.environ["UGG_DEXGRASPNET_SAMPLE"] = str(_BESIDE)

from ugg.reference_data import DEXGRASPNET_SAMPLE, MISSING  # noqa: E402


def run_cli(*args: str, check: bool = True, timeout: float = 900, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``ugg-pipeline`` in a subprocess, as a user would."""
    full_env = {**os.environ, **(env or {})}
    result = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=full_env,
    )
    if check and result.returncode != 0:
        raise AssertionError(f"ugg-pipeline {' '.join(args)} exited {result.returncode}\n{result.stdout}\n{result.stderr}")
    return result


@pytest.fixture
def scratch_backend_registry():
    """The trial registry as it was before the test: what a test registers is gone after it."""
    from workers.trials.backend import REGISTERED
    from workers.trials.registry import registered

    saved = dict(registered())
    yield REGISTERED
    REGISTERED.clear()
    REGISTERED.update(saved)


def descendants(pid: int) -> list[tuple[int, str]]:
    """(pid, command line) of every live descendant of ``pid``: a test kills only processes it
    started, never others' by name."""
    try:
        children = psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []
    found = []
    for child in children:
        try:
            found.append((child.pid, " ".join(child.cmdline())))
        except psutil.Error:
            continue  # it exited (or became a zombie) between the listing and the read
    return found


@pytest.fixture(scope="session")
def dexgraspnet_sample() -> Path:
    if not (DEXGRASPNET_SAMPLE / "meshdata").is_dir():
        pytest.skip(MISSING)
    return DEXGRASPNET_SAMPLE


#: The test files that took longest (``--durations`` on the 2-core machine, 2026-12-20), run first:
#: with a file per xdist worker at a time, a heavy file left for last keeps one worker busy while
#: the other idles. The first two pair CoACD on builtin:8 (both cores) with SAPIEN on the sample.
SLOWEST_FILES_FIRST = (
    "tests/pipeline/test_label.py",
    "tests/workers/trials/test_dexgraspnet.py",
    "tests/orchestration/test_cluster.py",
    "tests/pipeline/test_refresh.py",
    "tests/orchestration/test_train_gen.py",
    "tests/disc/test_train.py",
    "tests/orchestration/test_train_disc.py",
    "tests/orchestration/test_loop.py",
    "tests/disc/test_train_ray.py",
    "tests/pipeline/test_label_inputs.py",
    "tests/gen/test_overfit.py",
)


def pytest_collection_modifyitems(config, items) -> None:
    """``SLOWEST_FILES_FIRST`` first, in that order; every other file after them, as collected
    (the sort is stable, so the tests inside a file keep their order)."""
    rank = {path: index for index, path in enumerate(SLOWEST_FILES_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::", 1)[0], len(rank)))


def _once_per_run(tmp_path_factory, name: str, build) -> tuple[Path, dict]:
    """``build(folder) -> dict`` run once for the whole test run, its folder and result shared.

    Under pytest-xdist every worker is its own session, so a session fixture would be built once
    per worker (CoACD on builtin:8 twice, about 110 s each); the workers share the parent of their
    base temp folders, and a file lock there lets the first build and the others wait and reuse.
    Without xdist this is a plain session fixture folder. The folder is read-only by contract:
    tests copy it before they write.
    """
    if "PYTEST_XDIST_WORKER" not in os.environ:
        folder = tmp_path_factory.mktemp(name)
        return folder, build(folder)
    shared = tmp_path_factory.getbasetemp().parent
    folder, done = shared / name, shared / f"{name}.json"
    with open(shared / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir()
            done.write_text(json.dumps(build(folder)))
    return folder, json.loads(done.read_text())


@pytest.fixture(scope="session")
def builtin8_root(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """``objects add builtin:8`` run once through the CLI on an embedded Ray (real CoACD); read-only."""

    def build(root: Path) -> dict:
        result = run_cli("objects", "add", "builtin:8", "--root", str(root), "--workers", "2")
        return {"args": result.args, "returncode": result.returncode, "stdout": result.stdout, "stderr": result.stderr}

    root, result = _once_per_run(tmp_path_factory, "builtin8", build)
    return root, subprocess.CompletedProcess(**result)


@pytest.fixture
def catalogued_root(builtin8_root, tmp_path) -> Path:
    """A private copy of the builtin:8 catalogue (and its caches) for a test to write into."""
    copy = tmp_path / "root"
    shutil.copytree(builtin8_root[0], copy)
    return copy


@pytest.fixture(scope="session")
def gen_labelled_root(builtin8_root, tmp_path_factory) -> Path:
    """Three built-in objects, 8 seed candidates each at one scale, labelled in SAPIEN: with 150 seed
    iterations most of them hold, so a generator has successful rows to train on."""
    root = tmp_path_factory.mktemp("gen-labelled") / "root"
    shutil.copytree(builtin8_root[0], root)
    run_cli("label", "--root", str(root), "--objects", "builtin:3", "--generator", "seed:iterations=150,batch_size=8",
            "--scales", "0.1", "--candidates-per-object", "8", "--shards", "2", "--executor", "inline")
    return root


@pytest.fixture(scope="session")
def leap_labelled_root(tmp_path_factory) -> Path:
    """Two small meshes, 4 candidates each at one scale, of the LEAP Hand, labelled in SAPIEN with cheap seed settings."""
    import trimesh

    base = tmp_path_factory.mktemp("leap-labelled")
    meshes = base / "meshes"
    meshes.mkdir()
    trimesh.creation.box(extents=(1.0, 0.7, 0.5)).export(meshes / "box.obj")
    trimesh.creation.cylinder(radius=0.4, height=1.0).export(meshes / "can.obj")
    root = base / "root"
    run_cli("label", "--root", str(root), "--objects", str(meshes), "--hand", "leap",
            "--generator", "seed:iterations=20,batch_size=4", "--scales", "0.08", "--candidates-per-object", "4",
            "--shards", "2", "--executor", "inline")
    return root


@pytest.fixture(scope="session")
def small_labelled_root(tmp_path_factory) -> Path:
    """Four small meshes, 3 candidates each at one scale, labelled in SAPIEN with cheap seed settings."""
    import trimesh

    base = tmp_path_factory.mktemp("small-labelled")
    meshes = base / "meshes"
    meshes.mkdir()
    trimesh.creation.box(extents=(1.0, 0.7, 0.5)).export(meshes / "box.obj")
    trimesh.creation.icosphere(subdivisions=2).export(meshes / "ball.obj")
    trimesh.creation.cylinder(radius=0.4, height=1.0).export(meshes / "can.obj")
    trimesh.creation.capsule(radius=0.3, height=0.8).export(meshes / "pill.obj")
    root = base / "root"
    run_cli("label", "--root", str(root), "--objects", str(meshes), "--generator", "seed:iterations=10,batch_size=2",
            "--scales", "0.1", "--candidates-per-object", "3", "--shards", "3", "--executor", "inline")
    return root


@pytest.fixture(scope="module")
def s3():
    """A real S3 API server (moto) on 127.0.0.1, one per test module; see ``tests.s3server``."""
    from tests.s3server import s3_server

    with s3_server() as server:
        yield server
