"""Trial rate and label bytes of this tree against a baseline tree, on the DexGraspNet sample, runs alternating.

Each run labels every ``--every``-th sample grasp with ``--backend`` in a fresh
process whose imports come from one tree (``PYTHONPATH``), one torch thread,
and reports trials per CPU second of that process (sampling aside: the sample's
grasps are given). Runs alternate baseline, this tree, baseline, ... so that a
drift of the machine's speed falls on both; the ratio is taken per pair and its
median printed. Every label column (``workers.trials.labels.LABEL_COLUMNS`` of
each tree, timing aside) of every run is compared byte for byte with the first
baseline run.

    git archive REV | tar -x -C /tmp/trials-base
    UGG_DEXGRASPNET_SAMPLE=DIR python benchmarks/compare_trials.py --baseline /tmp/trials-base \\
        --backend sapien-gravity-v1 --repeats 3 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent.parent


def child(out: str, backend_name: str, every: int) -> None:
    """Label the sample in this process (imports from whichever tree is on the path); write rate and labels."""
    import time

    import torch

    from schemas import GRASPS_TIMING_COLUMNS
    from ugg.reference_data import DEXGRASPNET_SAMPLE
    from workers.trials import make_backend
    from workers.trials.calibration import load_dexgraspnet_sample
    from workers.trials.labels import LABEL_COLUMNS

    torch.set_num_threads(1)
    sets = load_dexgraspnet_sample(DEXGRASPNET_SAMPLE)
    backend = make_backend(backend_name)
    # That tree's own label columns, per candidate (the one-value-per-run ones stacked per call).
    columns: dict[str, list] = {name: [] for name in LABEL_COLUMNS if name not in GRASPS_TIMING_COLUMNS}
    n, start = 0, time.process_time()
    for calibration in sets:
        poses = calibration.poses[::every]
        labels = backend.run(calibration.obj, poses)
        n += len(poses)
        for name, parts in columns.items():
            parts.append(np.atleast_1d(np.asarray(getattr(labels, name))))
    rate = n / (time.process_time() - start)
    backend.close()
    arrays = {f"label:{name}": np.concatenate(parts).astype(str) if parts[0].dtype.kind in "OU" else np.concatenate(parts)
              for name, parts in columns.items()}
    np.savez(out, rate=np.array(rate), candidates=np.array(n), **arrays)


def run_tree(tree: Path, backend: str, every: int, out: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    subprocess.run([sys.executable, __file__, "--child", str(out), "--backend", backend, "--every", str(every)],
                   env=env, check=True, cwd=tree)
    with np.load(out) as data:
        return {name: data[name] for name in data.files}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", type=Path, help="a source tree of the code to compare against")
    parser.add_argument("--backend", default="sapien-gravity-v1")
    parser.add_argument("--every", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", default=None)
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.child, args.backend, args.every)
        return
    if args.baseline is None or not (args.baseline / "workers" / "trials").is_dir():
        raise SystemExit(f"--baseline {args.baseline}: not a source tree of this project (no workers/trials)")
    rates: dict[str, list[float]] = {"baseline": [], "this tree": []}
    equal = {"baseline": [], "this tree": []}
    reference = None
    with tempfile.TemporaryDirectory() as scratch:
        for repeat in range(args.repeats):
            for name, tree in (("baseline", args.baseline.resolve()), ("this tree", HERE)):
                result = run_tree(tree, args.backend, args.every, Path(scratch) / f"{name}-{repeat}.npz".replace(" ", "-"))
                rates[name].append(float(result["rate"]))
                if reference is None:
                    reference = result
                labels = sorted(k for k in reference if k.startswith("label:"))
                same = sorted(k for k in result if k.startswith("label:")) == labels and all(
                    result[c].shape == reference[c].shape and result[c].tobytes() == reference[c].tobytes() for c in labels)
                equal[name].append(same)
                print(f"{name} repeat {repeat}: {rates[name][-1]:.2f} trials/s/core, labels = first baseline run: {same}",
                      flush=True)
    ratios = [b / a for a, b in zip(rates["baseline"], rates["this tree"])]
    summary = {
        "backend": args.backend, "candidates": int(reference["candidates"]),
        "baseline_trials_per_s_core": statistics.median(rates["baseline"]), "baseline_runs": rates["baseline"],
        "trials_per_s_core": statistics.median(rates["this tree"]), "runs": rates["this tree"],
        "ratios": ratios, "median_ratio": statistics.median(ratios),
        "labels_equal": all(equal["baseline"]) and all(equal["this tree"]),
    }
    print(json.dumps(summary, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
