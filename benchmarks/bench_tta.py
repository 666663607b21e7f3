"""Test-time adaptation settings against SAPIEN labels, on the same diffusion samples.

For each generator spec (``ugg[:DIR][,KEY=VALUE...]``, e.g. ``ugg:,tta_steps=200``)
every catalogued (object, scale) of ROOT among ``--objects`` gets ``--candidates``
grasps from the same sampling seed, so the specs that differ only in their TTA
settings adapt the very same raw samples; each grasp is labelled by the default
SAPIEN protocol in this process. Prints success, success_all6, mean max
penetration, joint-angle entropy, CPU seconds (all, and sampling's per grasp), the yield (successful
grasps per CPU second of sampling + labelling, both in this process) and success by scale per spec; with two or more specs,
each against the first slot by slot (grasps gained and lost, the two-sided
sign test's p). ``--json`` also keeps every slot's labels. Objects are named as in ``builtin:NAME,...``;
pass held-out ones (a generator's ``config.json`` lists its split).

    PYTHONPATH=. python benchmarks/bench_tta.py --root ROOT --objects 005,008 --scales 0.1 \\
        --specs "ugg;ugg:,tta_steps=200"
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", required=True, help="a catalogued dataset root (read only)")
    parser.add_argument("--objects", required=True, help="object names, comma-separated")
    parser.add_argument("--scales", default="0.1")
    parser.add_argument("--candidates", type=int, default=16, help="grasps per (object, scale)")
    parser.add_argument("--specs", required=True, help="generator specs separated by ';'")
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--json", default=None, help="also write the results here")
    args = parser.parse_args()

    import torch

    from ugg.generators import make_generator
    from ugg.hand.registry import get_hand
    from ugg.metrics.entropy import joint_angle_entropy
    from workers.catalogue import load_instance, object_refs
    from workers.dataset import Dataset
    from workers.storage import Root
    from workers.trials import make_backend

    torch.set_num_threads(1)
    names = set(args.objects.split(","))
    scales = [float(s) for s in args.scales.split(",")]
    store = Root.open(args.root)
    refs = [
        ref for ref in object_refs(Dataset(store).catalogue(None))
        if ref.name in names and any(abs(ref.scale - s) < 1e-4 for s in scales)
    ]
    missing = names - {ref.name for ref in refs}
    if missing:
        raise SystemExit(f"{args.root}: no catalogue rows at scales {args.scales} for {', '.join(sorted(missing))}")
    objects = [load_instance(store.uri, ref) for ref in refs]
    from scipy.stats import binomtest

    backend = make_backend("sapien")
    results = []
    first_success = None
    for spec in args.specs.split(";"):
        generator = make_generator(spec)
        start = time.process_time()
        poses = [generator.sample_range(obj, 0, args.candidates, seed=args.seed).hand_poses for obj in objects]
        sample_cpu_s = time.process_time() - start
        labels = [backend.run(obj, pose) for obj, pose in zip(objects, poses)]
        cpu_s = time.process_time() - start
        success = np.concatenate([label.success for label in labels]).astype(bool)
        hand = get_hand(generator.hand_id)
        entropy = joint_angle_entropy(np.concatenate(poses)[:, 9:], hand.joint_lower, hand.joint_upper)
        slot_scales = np.concatenate([np.full(len(label.success), ref.scale) for ref, label in zip(refs, labels)])
        row = {
            "spec": spec,
            "candidates": len(success),
            "success": float(np.mean(success)),
            "success_all6": float(np.mean(np.concatenate([label.success_all6 for label in labels]))),
            "mean_max_penetration_mm": 1000 * float(np.nanmean(np.concatenate([label.max_penetration_m for label in labels]))),
            "entropy_nats": entropy.mean_nats,
            "cpu_s": cpu_s,
            "sample_cpu_s_per_grasp": sample_cpu_s / len(success),
            "successes_per_cpu_s": float(np.sum(success)) / cpu_s,
            "success_by_scale": {f"{s:g}": float(np.mean(success[np.isclose(slot_scales, s)])) for s in scales},
        }
        if first_success is None:
            first_success = success
        else:
            gained, lost = int(np.sum(success & ~first_success)), int(np.sum(~success & first_success))
            row.update(gained=gained, lost=lost,
                       sign_p=float(binomtest(gained, gained + lost).pvalue) if gained + lost else 1.0)
        print(json.dumps(row), flush=True)
        row["slots"] = {"object": [ref.name for ref, label in zip(refs, labels) for _ in label.success],
                        "scale": slot_scales.tolist(), "success": success.tolist(),
                        "success_all6": np.concatenate([label.success_all6 for label in labels]).astype(bool).tolist()}
        results.append(row)
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"root": args.root, "objects": sorted(names), "scales": scales, "results": results}, handle, indent=2)


if __name__ == "__main__":
    main()
