"""Time of a no-op refresh on a root with N objects, and of a refresh that adds a few.

    nice -n 10 python benchmarks/bench_refresh.py --objects 64 --add 4 --work /tmp/bench-refresh

Builds N simple real meshes (boxes, spheres, cylinders, capsules of varied
proportions), refreshes them into a fresh root once (not timed: CoACD and
labelling of everything), then times through the CLI, as a scheduler runs it:

- ``repeats`` no-op refreshes (nothing new: every file is hashed, nothing is
  read as a mesh, Ray is not started, no file is written);
- one refresh after ``add`` new meshes arrived (those are prepared,
  decomposed and labelled; the rest is recognised by content).

Each refresh runs with the tiny labelling settings of the tests, on the
inline executor, so the times measure the refresh's own overhead plus the
new objects' work, not a cluster's start-up.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

SETTINGS = ["--generator", "seed:iterations=10", "--scales", "0.1", "--candidates-per-object", "2",
            "--executor", "inline", "--shards", "4"]


def write_meshes(folder: Path, first: int, count: int) -> None:
    import trimesh

    folder.mkdir(parents=True, exist_ok=True)
    for index in range(first, first + count):
        kind, step = index % 4, 1.0 + 0.05 * (index // 4)
        if kind == 0:
            mesh = trimesh.creation.box((1.0, 0.5 * step, 0.3 + 0.02 * index))
        elif kind == 1:
            mesh = trimesh.creation.icosphere(subdivisions=2, radius=step)
            mesh.apply_scale((1.0, 0.8, 0.6 + 0.01 * index))
        elif kind == 2:
            mesh = trimesh.creation.cylinder(radius=0.3 * step, height=1.0 + 0.03 * index, sections=24)
        else:
            mesh = trimesh.creation.capsule(height=0.8 + 0.02 * index, radius=0.25 * step)
        mesh.export(folder / f"mesh-{index:03d}.obj")


def refresh(root: Path, source: Path) -> tuple[float, subprocess.CompletedProcess]:
    started = time.perf_counter()
    result = subprocess.run([sys.executable, "-m", "pipeline.cli", "refresh", "--root", str(root), "--objects",
                             str(source), *SETTINGS], capture_output=True, text=True)
    elapsed = time.perf_counter() - started
    if result.returncode != 0:
        raise SystemExit(f"refresh exited {result.returncode}: {result.stderr[-2000:]}")
    return elapsed, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--objects", type=int, default=64)
    parser.add_argument("--add", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--work", type=Path, required=True, help="An empty folder for the meshes and the root.")
    args = parser.parse_args()

    source, root = args.work / "incoming", args.work / "root"
    write_meshes(source, 0, args.objects)
    build_s, _ = refresh(root, source)
    print(f"initial refresh of {args.objects} objects (CoACD + labelling, not the target): {build_s:.1f} s")

    noop = []
    for _ in range(args.repeats):
        elapsed, result = refresh(root, source)
        assert result.stderr.strip().startswith("nothing new"), result.stderr
        noop.append(elapsed)
    print(f"no-op refresh on {args.objects} objects: median {statistics.median(noop):.2f} s "
          f"(min {min(noop):.2f}, max {max(noop):.2f}, n={len(noop)}); python start-up included")

    write_meshes(source, args.objects, args.add)
    add_s, result = refresh(root, source)
    print(f"refresh adding {args.add} objects to {args.objects}: {add_s:.1f} s -- {result.stderr.strip().splitlines()[-1]}")


if __name__ == "__main__":
    main()
