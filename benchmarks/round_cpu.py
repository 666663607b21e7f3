"""Where a 2-worker round's CPU goes: CPU seconds per process of one ``label`` run, against raw.

Runs the throughput issue's round (``bench_label.py``'s defaults for the seed: builtin:4, scales
0.06 and 0.1, 16 candidates each, 8 shards) on a copy of a catalogued ROOT with ``--workers``
embedded workers, polls every process the command starts (psutil, every 0.2 s), and prints
each one's CPU seconds (user + system) as last seen: the sampling/trial actors (the ``--workers``
busiest processes besides the driver), the driver, and Ray's own daemons (GCS, raylet, dashboard
and its agents, log monitor, autoscaler monitor). Then measures raw (``bench_label.raw_rate``: the
same candidates in this process, one core, first calls untimed, by the wall clock, which alone on
a core is at least its CPU time) so the actors' CPU seconds per candidate can be set beside it.

    PYTHONPATH=. python benchmarks/round_cpu.py --catalogued ROOT
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil


def main() -> None:
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_label import copy_catalogue, label_command, raw_rate, round_args

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--catalogued", required=True, metavar="ROOT", help="a root whose catalogue holds the objects at the scales")
    parser.add_argument("--objects", default="builtin:4")
    parser.add_argument("--generator", default="seed")
    parser.add_argument("--scales", default="0.06,0.1")
    parser.add_argument("--candidates-per-object", type=int, default=16)
    parser.add_argument("--backend", default="sapien")
    parser.add_argument("--shards", type=int, default=8)
    parser.add_argument("--workers", type=int, default=2)
    options = parser.parse_args()

    work = Path(tempfile.mkdtemp(prefix="round-cpu-"))
    try:
        copy_catalogue(Path(options.catalogued), work / "root")
        copy_catalogue(Path(options.catalogued), work / "raw")
        args = round_args(options.objects, options.generator, options.scales, options.candidates_per_object,
                          options.backend, options.shards)
        start = time.perf_counter()
        driver = subprocess.Popen(label_command(work / "root", args, options.workers))
        driver_process = psutil.Process(driver.pid)
        seen: dict[int, tuple[str, float]] = {}
        while driver.poll() is None:
            try:
                processes = [driver_process, *driver_process.children(recursive=True)]
            except psutil.NoSuchProcess:
                processes = []  # it exited after the poll: the next poll reaps it and sets its return code
            for process in processes:
                try:
                    cmdline = "driver" if process.pid == driver.pid else " ".join(process.cmdline())
                    times = process.cpu_times()
                    seen[process.pid] = (cmdline, times.user + times.system)
                except psutil.Error:
                    pass  # it exited between the listing and the read: its last reading stands
            time.sleep(0.2)
        wall = time.perf_counter() - start
        if driver.returncode:
            raise SystemExit(f"label exited {driver.returncode}")
        scales = tuple(float(s) for s in options.scales.split(","))
        raw, candidates = raw_rate(work / "raw", options.objects, options.generator, scales,
                                   options.candidates_per_object, options.backend)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    rows = sorted(seen.items(), key=lambda item: -item[1][1])
    # The actors are the --workers busiest processes besides the driver (their titles are Ray's, and one
    # is sometimes read empty).
    actors = [t for pid, (_, t) in rows if pid != driver.pid][: options.workers]
    print(f"{candidates} candidates, {options.workers} workers: {wall:.1f} s wall, "
          f"{sum(t for _, t in seen.values()):.1f} CPU s of {options.workers * wall:.1f} available")
    for _pid, (cmdline, seconds) in rows:
        if seconds >= 0.3:
            print(f"{seconds:7.2f} CPU s  {(cmdline.strip() or '(Ray worker, title cleared)')[:100]}")
    print(f"the {len(actors)} actors: {sum(actors):.1f} CPU s, {sum(actors) / candidates:.3f} per candidate; "
          f"raw: {1 / raw:.3f} s of one core per candidate ({raw:.2f}/s, wall clock of one process, after the run)")


if __name__ == "__main__":
    main()
