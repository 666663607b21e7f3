"""Q1 (``ugg.metrics.q1``) on DexGraspNet's sample grasps (validated in Isaac Gym), with the contacts
that DESIGN §7 counts (every hand link within 1 cm, one per link) and with variants that show what
moves the number: the fingertips only, every surface point (no one-per-link), the threshold, the
torque weight and the friction.

    PYTHONPATH=. python benchmarks/bench_q1.py [--every K] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--every", type=int, default=1, help="use every K-th grasp of each (object, scale)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    from ugg.metrics.q1 import Q1Params, epsilon_quality, grasp_contacts
    from ugg.reference_data import MISSING, dexgraspnet_sample

    if dexgraspnet_sample() is None:
        sys.exit(MISSING)
    from workers.trials.calibration import load_dexgraspnet_sample

    base = Q1Params()
    started = time.perf_counter()
    contacts = [(c, s.obj.scale) for s in load_dexgraspnet_sample()
                for c in grasp_contacts(s.poses[:: args.every], s.obj.points, s.obj.normals, base, hand="shadow")]
    contact_s = time.perf_counter() - started
    distal = [i for i, name in enumerate(SHADOW.link_names) if name.endswith("distal")]
    variants = {
        "DESIGN §7 (1 cm, one per link, mu 1, 8 edges, lambda 10)": (base, lambda c: slice(None)),
        "fingertips (distal links) only": (base, lambda c: np.isin(c.link, distal)),
        "threshold 5 mm": (base, lambda c: c.distance < 0.005),
        "threshold 2 mm": (base, lambda c: c.distance < 0.002),
        "torque weight 1": (dataclasses.replace(base, torque_weight=1.0), lambda c: slice(None)),
        "friction 0.5": (dataclasses.replace(base, friction=0.5), lambda c: slice(None)),
    }
    results = {"grasps": len(contacts), "contacts_per_grasp": float(np.mean([len(c.link) for c, _ in contacts]))}
    for name, (params, keep) in variants.items():
        started = time.perf_counter()
        values = np.array([epsilon_quality(c.points[keep(c)], c.normals[keep(c)], params) for c, _ in contacts])
        hull_s = time.perf_counter() - started
        results[name] = {"mean": float(values.mean()), "median": float(np.median(values)),
                         "zero": float(np.mean(values == 0)), "ms_per_grasp": 1000 * hull_s / len(values)}
        print(f"{name:58s} mean {values.mean():.4f}  median {np.median(values):.4f}  zero {100 * np.mean(values == 0):4.1f} %"
              f"  {1000 * hull_s / len(values):.1f} ms/grasp")
    results["contacts_ms_per_grasp"] = 1000 * contact_s / len(contacts)
    print(f"{len(contacts)} grasps, {results['contacts_per_grasp']:.1f} contacts each; "
          f"contacts {results['contacts_ms_per_grasp']:.1f} ms/grasp")
    if args.json:
        with open(args.json, "w") as out:
            json.dump(results, out, indent=2)


if __name__ == "__main__":
    main()
