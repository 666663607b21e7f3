"""The round engine: `label`'s rate against an earlier commit, memory with and without the in-flight bound,
and Ray Data's actor pool against the engine's own runner, on the same inputs in one run.

Default inputs replay the DexGraspNet sample (494 grasps; no generator cost, so the numbers are the
engine's own overhead over SAPIEN); the catalogue is built once before any timing, and every variant
labels a fresh copy of it.

- ``--before REV``: also run ``label`` from a git worktree of REV (e.g. the commit before the engine
  was rewritten), alternating with the current code, ``--repeats`` times each; medians are printed.
- memory: a ``--memory-shards`` round (64) with the default bound (twice the workers) and with
  ``--max-in-flight`` equal to the shard count (everything submitted at once, as the earlier engine
  did); peak RSS of the driver's whole process tree (driver, raylet, workers), sampled from /proc.
- Ray Data: the same round driven in-process by ``orchestration.rounds.run_round`` with a runner that
  maps the chain over a Ray Dataset with an actor pool (``Dataset.map`` with a callable class), against
  ``RayRunner``.

    PYTHONPATH=. python benchmarks/bench_round_engine.py --before 2eb80fb --json /tmp/bench_round_engine.json
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil

from ugg.reference_data import DEXGRASPNET_SAMPLE, MISSING, dexgraspnet_sample


def _tree_rss(pid: int) -> int:
    """Resident bytes of ``pid`` and all its descendants."""
    try:
        root = psutil.Process(pid)
        processes = [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        return 0
    total = 0
    for process in processes:
        try:
            total += process.memory_info().rss
        except psutil.Error:
            continue  # it exited between the listing and the read
    return total


def run_label(root: Path, args: list[str], pythonpath: str, extra: tuple[str, ...] = ()) -> dict:
    """One ``label`` command; wall time, the round's rate and the peak RSS of its process tree."""
    env = {**os.environ, "PYTHONPATH": pythonpath}
    start = time.perf_counter()
    process = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "--quiet", "label", "--root", str(root), *args, *extra],
        env=env, start_new_session=True,
    )
    peak = 0
    while process.poll() is None:
        peak = max(peak, _tree_rss(process.pid))
        time.sleep(0.1)
    wall = time.perf_counter() - start
    if process.returncode:
        raise SystemExit(f"label {' '.join(args)} exited {process.returncode}")
    report = json.loads((root / "reports" / "round-0000.json").read_text())
    return {"wall_s": wall, "rows": report["rows"], "phase_rate": report["trials_per_s"],
            "command_rate": report["rows"] / wall, "peak_tree_rss_mb": peak / 2**20}


class RayDataRunner:
    """The chain mapped over a Ray Dataset by an actor pool: the alternative to ``RayRunner`` measured here."""

    name = "ray"

    def __init__(self, workers: int):
        self.workers = workers

    def run(self, chain, items, on_retry=None):
        import ray.data

        from workers.stages import run_stages

        stages = chain.stages
        if not items:
            return

        class ApplyChain:
            def __call__(self, row: dict) -> dict:
                return {"index": row["index"], "outcome": run_stages(stages, row["work"])}

        dataset = ray.data.from_items([{"index": i, "work": w} for i, w in enumerate(items)], override_num_blocks=len(items))
        mapped = dataset.map(ApplyChain, concurrency=self.workers, num_cpus=1)
        for row in mapped.iter_rows():
            yield row["index"], row["outcome"], 1

    def map(self, stage, items):
        from workers.stages import Chain

        for index, outcome, _ in self.run(Chain((stage,)), items):
            yield index, outcome


def run_in_process(root: Path, request_args: dict, runner_kind: str, workers: int) -> dict:
    from orchestration.rounds import RoundRequest, run_round
    from orchestration.runner import RayRunner
    from orchestration.runtime import start_ray, stop_ray

    session = start_ray(None, workers)
    try:
        runner = RayDataRunner(workers) if runner_kind == "ray-data" else RayRunner()
        start = time.perf_counter()
        summary = run_round(RoundRequest(root=str(root), **request_args), runner=runner)
        wall = time.perf_counter() - start
    finally:
        stop_ray(session)
    return {"wall_s": wall, "rows": summary.rows, "phase_rate": summary.trials_per_s, "command_rate": summary.rows / wall}


def _dump(results: dict, path: Path | None) -> None:
    """Results so far (a long benchmark that fails late keeps what it measured)."""
    print(json.dumps(results, default=str), flush=True)
    if path:
        path.write_text(json.dumps(results, indent=2, default=str) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--before", help="git revision to compare with (run from a temporary worktree)")
    parser.add_argument("--after", default="HEAD", help="git revision measured as the current code (a temporary worktree, "
                        "so edits made while the benchmark runs do not leak in)")
    parser.add_argument("--after-args", default="", help="extra label arguments for the current code only, e.g. "
                        "'--protocol gravity-6dir-v1' to compare with a revision that knows only v1")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--shards", type=int, default=8)
    parser.add_argument("--memory-shards", type=int, default=64)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--only-runners", action="store_true", help="measure only RayRunner against Ray Data")
    options = parser.parse_args()
    if dexgraspnet_sample() is None:
        raise SystemExit(MISSING)
    objects, generator = f"dexgraspnet:{DEXGRASPNET_SAMPLE / 'meshdata'}", f"dexgraspnet:{DEXGRASPNET_SAMPLE / 'dataset'}"
    args = ["--objects", objects, "--generator", generator, "--workers", str(options.workers)]

    here = str(Path(__file__).resolve().parents[1])
    work = Path(tempfile.mkdtemp(prefix="bench-round-engine-"))
    results: dict = {"inputs": args, "workers": options.workers}
    try:
        base = work / "catalogued"
        subprocess.run([sys.executable, "-m", "pipeline.cli", "--quiet", "objects", "add", objects, "--root", str(base),
                        "--executor", "inline"], check=True, env={**os.environ, "PYTHONPATH": here})
        trees = {"current": (options.after, work / "after")}
        if options.before:
            trees[f"before ({options.before})"] = (options.before, work / "before")
        variants = {}
        if options.only_runners:
            trees = {}
        for name, (revision, folder) in trees.items():
            subprocess.run(["git", "-C", here, "worktree", "add", "--detach", str(folder), revision], check=True,
                           capture_output=True)
            variants[name] = str(folder)
        after_args = options.after_args.split()
        runs: dict[str, list[dict]] = {name: [] for name in variants}
        for repeat in range(0 if options.only_runners else options.repeats):
            for name, path in variants.items():
                root = work / f"{name.split()[0]}-{repeat}"
                shutil.copytree(base, root)
                extra = tuple(after_args) if name == "current" else ()
                runs[name].append(run_label(root, [*args, "--shards", str(options.shards)], path, extra))
                shutil.rmtree(root)
        results["label"] = {
            name: {key: statistics.median(r[key] for r in rs) for key in ("wall_s", "phase_rate", "command_rate", "peak_tree_rss_mb")}
            for name, rs in runs.items()
        }
        results["label_runs"] = runs
        _dump(results, options.json)

        memory = {}
        for label_, extra in () if options.only_runners else (
            ("bounded (default)", ()), ("unbounded", ("--max-in-flight", str(options.memory_shards)))
        ):
            root = work / f"memory-{len(memory)}"
            shutil.copytree(base, root)
            memory[label_] = run_label(root, [*args, "--shards", str(options.memory_shards)], variants["current"],
                                       (*after_args, *extra))
            shutil.rmtree(root)
        if options.before and not options.only_runners:
            root = work / "memory-before"
            shutil.copytree(base, root)
            memory[f"before ({options.before})"] = run_label(root, [*args, "--shards", str(options.memory_shards)],
                                                             variants[f"before ({options.before})"])
        results["memory"] = memory
        _dump(results, options.json)

        request = {"objects": objects, "generator": generator, "shards": options.shards}
        if "--protocol" in after_args:
            request["protocol"] = after_args[after_args.index("--protocol") + 1]
        engine_runs: dict[str, list[dict]] = {"ray-runner": [], "ray-data": []}
        for repeat in range(options.repeats):  # alternating, so a change of load hits both alike
            for kind in engine_runs:
                root = work / f"{kind}-{repeat}"
                shutil.copytree(base, root)
                engine_runs[kind].append(run_in_process(root, request, kind, options.workers))
                shutil.rmtree(root)
        results["runner_runs"] = engine_runs
        results["runners"] = {k: {key: statistics.median(r[key] for r in rs) for key in ("wall_s", "phase_rate")}
                              for k, rs in engine_runs.items()}
    finally:
        for folder in ("after", "before"):
            if (work / folder).exists():
                subprocess.run(["git", "-C", here, "worktree", "remove", "--force", str(work / folder)], capture_output=True)
        shutil.rmtree(work, ignore_errors=True)

    for name, r in results.get("label", {}).items():
        print(f"label {name}: {r['phase_rate']:.2f} rows/s in the round phase, {r['command_rate']:.2f} rows/s whole command "
              f"({r['wall_s']:.1f} s), peak tree RSS {r['peak_tree_rss_mb']:.0f} MiB")
    for name, r in results.get("memory", {}).items():
        print(f"{options.memory_shards} shards, {name}: peak tree RSS {r['peak_tree_rss_mb']:.0f} MiB, {r['wall_s']:.1f} s")
    for name, r in results["runners"].items():
        print(f"in-process round, {name}: {r['phase_rate']:.2f} rows/s in the round phase, {r['wall_s']:.1f} s")
    if options.json:
        options.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
