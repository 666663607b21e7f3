"""Time from ``ugg-pipeline <bad input>`` to its exit, for the current code and another checkout.

Each bad input is run as a user runs it (a fresh ``python -m pipeline.cli`` process), alternating
between the checkouts, ``--repeats`` times; the median wall time, the exit code, the number of
stderr lines and whether a root folder was left behind are printed per checkout. ``--before`` is a
folder holding another checkout (e.g. a ``git worktree add /tmp/x main``), put first on PYTHONPATH.

    nice -n 10 python benchmarks/bench_first_error.py --before /tmp/yourname/main-checkout --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]

#: (name, arguments with {root} and {file} placeholders).
CASES = [
    ("objects add /etc/passwd", ["objects", "add", "/etc/passwd", "--root", "{root}"]),
    ("label --objects /nonexistent", ["label", "--root", "{root}", "--objects", "/nonexistent"]),
    ("label --generator nosuch", ["label", "--root", "{root}", "--generator", "nosuch"]),
    ("label --generator seed:iterations=abc", ["label", "--root", "{root}", "--generator", "seed:iterations=abc"]),
    ("label --protocol nosuch", ["label", "--root", "{root}", "--protocol", "nosuch"]),
    ("label --root FILE", ["label", "--root", "{file}", "--objects", "builtin:1"]),
    ("objects list --root MISSING", ["objects", "list", "--root", "{root}"]),
]


def run_case(checkout: Path, args: list[str]) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-first-error-") as scratch:
        root, plain = Path(scratch) / "root", Path(scratch) / "file"
        plain.write_text("a file, not a folder\n")
        argv = [a.format(root=root, file=plain) for a in args]
        env = {**os.environ, "PYTHONPATH": str(checkout)}
        started = time.perf_counter()
        result = subprocess.run([sys.executable, "-m", "pipeline.cli", *argv], capture_output=True, text=True,
                                env=env, cwd=scratch, timeout=600)
        wall = time.perf_counter() - started
        return {"wall_s": wall, "code": result.returncode, "stderr_lines": len(result.stderr.splitlines()),
                "root_left": root.exists(), "first_line": (result.stderr.splitlines() or [""])[-1][:120]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--before", type=Path, help="another checkout to compare with")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, help="also write the results here")
    options = parser.parse_args()
    checkouts = {"after": HERE} if options.before is None else {"before": options.before, "after": HERE}
    results: dict[str, dict[str, list[dict]]] = {name: {label: [] for label in checkouts} for name, _ in CASES}
    for _ in range(options.repeats):
        for name, args in CASES:
            for label, checkout in checkouts.items():
                results[name][label].append(run_case(checkout, args))
    print(f"{'bad input':40s} " + " ".join(f"{label + ' median s':>16s} {'exit':>4s} {'lines':>5s} {'root':>4s}"
                                                for label in checkouts))
    summary = {}
    for name, _ in CASES:
        row, summary[name] = f"{name:40s} ", {}
        for label in checkouts:
            runs = results[name][label]
            median = statistics.median(r["wall_s"] for r in runs)
            last = runs[-1]
            summary[name][label] = {"median_s": median, "runs_s": [r["wall_s"] for r in runs], **last}
            row += f"{median:16.2f} {last['code']:4d} {last['stderr_lines']:5d} {'left' if last['root_left'] else '-':>4s} "
        print(row)
    for name, _ in CASES:
        for label in checkouts:
            print(f"  {label:6s} {name}: {summary[name][label]['first_line']}")
    if options.json:
        options.json.write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
