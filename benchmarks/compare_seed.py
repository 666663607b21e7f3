"""Seed generator before and after: ``bench_seed.py`` on the same inputs with two source trees.

For every scale of ``--scales``, runs this tree's ``benchmarks/bench_seed.py``
twice, one process at a time: first with the ``--baseline`` tree's code on
``PYTHONPATH`` (an export of an earlier commit), then with this tree's, on the
same objects, scale, seed and trial backend. Alternating per scale spreads a
change in the machine's load over both. Each run's JSON and poses go to
``--out``; then, for both versions, prints grasps per CPU second of the
sampling, success and success_all6 (with their standard errors), the mean max
penetration and the joint-angle entropy over all their grasps, by scale too,
and the ratio of the rates.

    git archive 2eb80fb | tar -x -C /tmp/seed-base        # seed-v1's code
    PYTHONPATH=. nice -n 10 python benchmarks/compare_seed.py --baseline /tmp/seed-base \\
        --objects builtin:8 --scales 0.06,0.1,0.15 --out /tmp/compare-seed
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

HERE = Path(__file__).resolve().parent


def run_bench(tree: Path, scale: str, args: argparse.Namespace, stem: Path) -> None:
    """``bench_seed.py`` at one scale with ``tree``'s code; its JSON and poses at ``stem``.*."""
    command = [
        sys.executable, str(HERE / "bench_seed.py"),
        "--objects", args.objects, "--scales", scale, "--candidates", str(args.candidates),
        "--seed", str(args.seed), "--backend", args.backend, "--root", args.root,
        "--json", f"{stem}.json", "--poses", f"{stem}.npz",
    ]  # fmt: skip
    environment = {**os.environ, "PYTHONPATH": str(tree)}
    print(f"$ PYTHONPATH={tree} {' '.join(command[1:])}", flush=True)
    subprocess.run(command, env=environment, check=True, cwd=tree)


def summarise(stems: list[Path], candidates: int) -> dict:
    """The pooled measures of one version's runs."""
    sys.path.insert(0, str(HERE))
    from bench_seed import joint_angle_entropy

    from ugg.conventions import POSE_JOINTS

    records = [json.loads(Path(f"{stem}.json").read_text()) for stem in stems]
    rows = [row for record in records for row in record["rows"]]
    poses = np.concatenate([np.load(f"{stem}.npz")["hand_poses"] for stem in stems])
    grasps = len(rows) * candidates
    entropy, entropy_std = joint_angle_entropy(poses[:, POSE_JOINTS], SHADOW.joint_lower, SHADOW.joint_upper)
    summary = {
        "generator": records[0]["generator"],
        "grasps": grasps,
        "cpu_s": sum(row["sample_cpu_s"] for row in rows),
        "grasps_per_cpu_s": grasps / sum(row["sample_cpu_s"] for row in rows),
        "max_penetration_mm": 1000 * float(np.mean([row["max_penetration_m"] for row in rows])),
        "joint_entropy_mean": entropy,
        "joint_entropy_std": entropy_std,
        "poses": poses,
    }
    if "success" in rows[0]:
        for key in ("success", "success_all6"):
            rate = float(np.mean([row[key] for row in rows]))
            summary[key], summary[f"{key}_se"] = rate, float(np.sqrt(rate * (1 - rate) / grasps))
        summary["per_scale"] = {
            f"{scale:g}": {
                key: float(np.mean([row[key] for row in rows if row["scale"] == scale]))
                for key in ("success", "success_all6", "max_penetration_m")
            }
            for scale in sorted({row["scale"] for row in rows})
        }
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", type=Path, required=True, help="source tree of the version to compare against")
    parser.add_argument("--objects", default="builtin:8")
    parser.add_argument("--scales", default="0.06,0.1,0.15")
    parser.add_argument("--candidates", type=int, default=32)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--backend", default="sapien")
    parser.add_argument("--root", default="/tmp/ugg-bench-root", help="dataset root the objects are catalogued in")
    parser.add_argument("--out", type=Path, default=Path("/tmp/compare-seed"))
    args = parser.parse_args()

    args.out.mkdir(parents=True, exist_ok=True)
    versions = {"baseline": args.baseline.resolve(), "current": HERE.parent}
    stems: dict[str, list[Path]] = {label: [] for label in versions}
    for scale in args.scales.split(","):
        for label, tree in versions.items():
            stem = args.out / f"{label}-{scale}"
            run_bench(tree, scale, args, stem)
            stems[label].append(stem)

    summaries = {label: summarise(stems[label], args.candidates) for label in versions}
    baseline, current = summaries["baseline"], summaries["current"]
    same_bytes = float(np.mean([a.tobytes() == b.tobytes() for a, b in zip(baseline["poses"], current["poses"])]))
    report = {
        label: {key: value for key, value in summary.items() if key != "poses"} for label, summary in summaries.items()
    }
    report["speedup_grasps_per_cpu_s"] = current["grasps_per_cpu_s"] / baseline["grasps_per_cpu_s"]
    report["poses_bitwise_equal"] = same_bytes
    text = json.dumps(report, indent=1)
    print(text)
    temporary = args.out / "comparison.json.tmp"
    temporary.write_text(text)
    temporary.replace(args.out / "comparison.json")


if __name__ == "__main__":
    main()
