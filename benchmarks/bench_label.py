"""End-to-end labelling throughput against the raw trial rate of the same backend.

One run measures, on the same objects and candidates:

- raw: the trial backend called directly in this process (one core), on
  every candidate of the round: the ceiling a single worker could reach;
- pipeline: ``ugg-pipeline label`` on an embedded Ray with 1 and with 2
  workers, from an already-catalogued root (so CoACD is not timed), as
  labelled candidates per second of the round's sample+simulate+write phase,
  of that phase after each worker's first shard (start-up excluded), and of
  the whole command (Ray start-up included).

The default inputs replay the DexGraspNet sample, so the generator costs
nothing and the ratio shows the pipeline's own overhead.

``--concurrent-raw`` also runs raw in two processes at once, each on its own
core: what this machine gives two workers with no pipeline at all (shared
caches and memory bandwidth, the VM's own scaling), so the round's share of
that sum is the pipeline's overhead alone, next to the share of 2 x raw.

    python benchmarks/bench_label.py
    python benchmarks/bench_label.py --objects builtin:4 --generator seed:iterations=60 --scales 0.1
    python benchmarks/bench_label.py --objects builtin:4 --generator seed --catalogued ROOT --workers 2 --concurrent-raw
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ugg.reference_data import DEXGRASPNET_SAMPLE as SAMPLE


def raw_rate(root: Path, objects: str, generator_spec: str, scales: tuple[float, ...], per_object: int, backend_name: str) -> tuple[float, int]:
    """Labelled candidates per second of the generator and the backend in this process, one core: the
    candidates' sampling plus their trials (a replay's sampling costs nothing, so there it is the
    backend's rate)."""
    import pyarrow.compute as pc
    import torch

    from ugg.conventions import scale_key
    from ugg.generators import make_generator
    from ugg.objects.sources import resolve_objects
    from workers.catalogue import load_instance, object_refs
    from workers.dataset import Dataset
    from workers.storage import Root
    from workers.trials import make_backend

    # A Ray worker given one CPU runs torch on one thread (Ray sets OMP_NUM_THREADS
    # to the task's CPUs); torch's default here is a thread per core, which would
    # let the "one core" ceiling use two (measured: 16.6 trials/s against 13.9).
    torch.set_num_threads(1)
    store = Root.open(root)
    generator = make_generator(generator_spec)
    wanted = {s.uri for s in resolve_objects(objects)}
    backend = make_backend(backend_name)
    total, elapsed, warmed = 0, 0.0, False
    for ref in object_refs(Dataset(store).catalogue(None, pc.field("source").isin(sorted(wanted)))):
        recorded = generator.recorded_counts(ref.name)
        count = recorded.get(ref.key[1], 0) if recorded is not None else (per_object if ref.key[1] in {scale_key(s) for s in scales} else 0)
        if not count:
            continue
        obj = load_instance(store.uri, ref)
        if not warmed:  # the generator's first call (torch kernels, caches) outside the timing
            generator.sample_range(obj, 0, 1, seed=0)
            warmed = True
        start = time.perf_counter()
        poses = generator.sample_range(obj, 0, count, seed=0).hand_poses
        elapsed += time.perf_counter() - start
        backend.run(obj, poses[:1])  # build the engine and cook the object outside the timing
        start = time.perf_counter()
        backend.run(obj, poses)
        elapsed += time.perf_counter() - start
        total += count
    return total / elapsed, total


def concurrent_raw(base: Path, objects: str, generator_spec: str, scales: tuple[float, ...], per_object: int,
                   backend_name: str, processes: int = 2) -> list[float]:
    """Raw rates of ``processes`` fresh processes running at once (spawned: nothing shared with this
    one; ``raw_rate`` only reads ``base``, so they can share it)."""
    args = (base, objects, generator_spec, scales, per_object, backend_name)
    with multiprocessing.get_context("spawn").Pool(processes) as pool:
        return [rate for rate, _ in pool.starmap(raw_rate, [args] * processes)]


def copy_catalogue(source: Path, target: Path) -> None:
    """``source``'s catalogue and caches only: rounds there would be resumed, not timed."""
    for part in ("objects", "cache"):
        shutil.copytree(source / part, target / part)


def round_args(objects: str, generator: str, scales: str, per_object: int, backend: str, shards: int) -> list[str]:
    """The ``label`` options of the round being timed (ROOT and workers aside)."""
    return ["--objects", objects, "--generator", generator, "--scales", scales,
            "--candidates-per-object", str(per_object), "--backend", backend, "--shards", str(shards)]


def label_command(root: Path, args: list[str], workers: int) -> list[str]:
    return [sys.executable, "-m", "pipeline.cli", "--quiet", "label", "--root", str(root), *args, "--workers", str(workers)]


def pipeline_rate(root: Path, args: list[str], workers: int) -> dict:
    start = time.perf_counter()
    subprocess.run(label_command(root, args, workers), check=True)
    wall = time.perf_counter() - start
    report = json.loads((root / "reports" / "round-0000.json").read_text())
    return {
        "rows": report["rows"],
        "phase_rate": report["trials_per_s"],
        "steady_rate": steady_rate(root, workers),
        "command_rate": report["rows"] / wall,
        "wall_s": wall,
    }


def steady_rate(root: Path, workers: int) -> float | None:
    """Rows per second once every worker has finished its first shard, from the shards'
    completion times (file mtimes): the rate without the per-worker start-up (imports,
    engine and object set-up), which a 20-second round cannot amortise."""
    import pyarrow.parquet as pq

    shards = sorted((root / "rounds" / "round-0000").glob("part-*.parquet"), key=lambda path: path.stat().st_mtime)
    if len(shards) <= workers:
        return None
    later = shards[workers:]
    span = later[-1].stat().st_mtime - shards[workers - 1].stat().st_mtime
    return sum(pq.read_metadata(path).num_rows for path in later) / span


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--objects", default=f"dexgraspnet:{SAMPLE / 'meshdata'}")
    parser.add_argument("--generator", default=f"dexgraspnet:{SAMPLE / 'dataset'}")
    parser.add_argument("--scales", default="0.1")
    parser.add_argument("--candidates-per-object", type=int, default=16)
    parser.add_argument("--backend", default="sapien")
    parser.add_argument("--shards", type=int, default=8)
    parser.add_argument("--workers", default="1,2", help="worker counts to run the pipeline with, comma-separated")
    parser.add_argument("--catalogued", default=None, metavar="ROOT",
                        help="copy this root's catalogue (it must hold the objects at the scales) instead of building one")
    parser.add_argument("--concurrent-raw", action="store_true",
                        help="also run raw in two processes at once (after the pipeline runs): the machine's own two-core ceiling")
    options = parser.parse_args()
    scales = tuple(round(float(s), 6) for s in options.scales.split(","))

    work = Path(tempfile.mkdtemp(prefix="bench-label-"))
    base = work / "catalogued"
    if options.catalogued:
        copy_catalogue(Path(options.catalogued), base)
    else:
        subprocess.run(
            [sys.executable, "-m", "pipeline.cli", "--quiet", "objects", "add", options.objects, "--root", str(base),
             "--executor", "inline", "--scales", ",".join(str(s) for s in scales) if not options.generator.startswith("dexgraspnet") else "0.06,0.08,0.1,0.12,0.15"],
            check=True,
        )
    args = round_args(options.objects, options.generator, options.scales, options.candidates_per_object,
                      options.backend, options.shards)
    # Raw before and after the pipeline runs, their mean the ceiling: this shared VM's speed drifts by
    # 10 to 30 % within minutes, more than the ratios being measured.
    raw_before, trials = raw_rate(base, options.objects, options.generator, scales, options.candidates_per_object, options.backend)
    results = {}
    for workers in (int(w) for w in options.workers.split(",")):
        root = work / f"workers-{workers}"
        shutil.copytree(base, root)
        results[workers] = pipeline_rate(root, args, workers)
    together = (concurrent_raw(base, options.objects, options.generator, scales, options.candidates_per_object, options.backend)
                if options.concurrent_raw else None)
    raw_after, _ = raw_rate(base, options.objects, options.generator, scales, options.candidates_per_object, options.backend)
    raw = (raw_before + raw_after) / 2
    shutil.rmtree(work, ignore_errors=True)

    print(f"backend {options.backend}, {trials} candidates, objects {options.objects}, generator {options.generator}")
    print(f"raw rate, sampling + trials (1 core, in process): {raw:.2f} candidates/s "
          f"(mean of {raw_before:.2f} before and {raw_after:.2f} after the pipeline runs)")
    if together:
        print(f"raw in {len(together)} processes at once: {' and '.join(f'{r:.2f}' for r in together)}/s, "
              f"together {sum(together):.2f}/s ({sum(together) / (len(together) * raw):.0%} of {len(together)} x raw)")
    for workers, r in results.items():
        if together and workers == len(together):
            print(f"pipeline, {workers} workers, against raw in {workers} processes at once: {r['phase_rate'] / sum(together):.0%} "
                  f"in the round phase" + (f", {r['steady_rate'] / sum(together):.0%} after each worker's first shard" if r["steady_rate"] else ""))
        print(
            f"pipeline, {workers} worker(s): {r['phase_rate']:.2f} candidates/s in the round phase "
            f"({r['phase_rate'] / (workers * raw):.0%} of {workers} x raw), "
            + (f"{r['steady_rate']:.2f}/s after each worker's first shard ({r['steady_rate'] / (workers * raw):.0%}), " if r["steady_rate"] else "")
            + f"{r['command_rate']:.2f}/s for the whole command "
            f"({r['wall_s']:.1f} s, Ray start-up included)"
        )


if __name__ == "__main__":
    main()
