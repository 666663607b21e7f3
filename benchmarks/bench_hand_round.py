"""A labelled round of one hand, measured: its labels, its joints' entropy, a pushed-off control and the other engine.

Reads round ``--round`` of ``--root`` (labelled by ``ugg-pipeline label --hand H``), and prints, over its
rows: success, success_all6, mean max penetration, joint-angle entropy (``ugg.metrics.entropy`` over the
hand's joint limits); then relabels the same poses

- pushed ``--pushed-off-m`` (default 10 cm) out of the back of the hand (``calibration.moved_back``) in
  the round's backend: a negative control, which should hold (almost) nothing;
- in ``--other-backend`` (default ``pybullet``, same protocol version): the agreement of the two
  engines on ``success`` and ``success_all6`` (the share of rows both label alike).

    PYTHONPATH=. python benchmarks/bench_hand_round.py --root ROOT --json out.json
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def relabel(dataset, round_index: int, rows, poses: np.ndarray, backend_name: str, protocol_json: str, hand: str):
    """(success, success_all6) arrays of ``poses`` labelled by ``backend_name``, object by object."""
    from workers.catalogue import InstanceCache, object_refs
    from workers.trials import make_backend, protocol_from_json

    backend = make_backend(backend_name, protocol_from_json(protocol_json), hand=hand)
    refs = {ref.key: ref for ref in object_refs(dataset.catalogue(None))}
    cache = InstanceCache()
    success = np.zeros(len(poses), bool)
    all6 = np.zeros(len(poses), bool)
    keys = [(o, round(float(s), 6)) for o, s in zip(rows["object_id"], rows["scale"])]
    for key in sorted(set(keys)):
        index = np.array([i for i, k in enumerate(keys) if k == key])
        ref = next(r for k, r in refs.items() if k[0] == key[0] and abs(k[1] - key[1]) < 1e-6)
        obj = cache.get(dataset.root.uri, ref)
        labels = backend.run(obj, poses[index])
        success[index], all6[index] = labels.success, labels.success_all6
    backend.close()
    return success, all6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", required=True)
    parser.add_argument("--round", type=int, default=0)
    parser.add_argument("--pushed-off-m", type=float, default=0.10)
    parser.add_argument("--other-backend", default="pybullet")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    from ugg.conventions import POSE_JOINTS
    from ugg.hand.registry import get_hand
    from ugg.metrics.entropy import joint_angle_entropy
    from workers.dataset import Dataset
    from workers.trials.calibration import moved_back

    dataset = Dataset.open(args.root)
    manifest = dataset.manifest(args.round)
    hand = get_hand(manifest.inputs.hand_id)
    columns = ["object_id", "object_name", "scale", "hand_pose", "success", "success_all6", "max_penetration_m", "status"]
    table = dataset.grasps([args.round], columns)
    rows = {name: table.column(name).to_pylist() for name in columns}
    poses = np.asarray(rows["hand_pose"], np.float64)
    ok = np.array([s == "ok" for s in rows["status"]])
    success, all6 = np.array(rows["success"]), np.array(rows["success_all6"])
    entropy = joint_angle_entropy(poses[:, POSE_JOINTS], hand.joint_lower, hand.joint_upper)
    by_scale = {}
    for scale in sorted(set(round(s, 6) for s in rows["scale"])):
        mask = np.isclose(rows["scale"], scale)
        by_scale[scale] = {"rows": int(mask.sum()), "success": float(success[mask].mean()),
                           "success_all6": float(all6[mask].mean()),
                           "mean_max_penetration_mm": 1000 * float(np.mean(np.asarray(rows["max_penetration_m"])[mask]))}
    summary = {
        "hand": hand.identity, "backend": manifest.inputs.backend, "protocol": manifest.inputs.protocol,
        "rows": len(poses), "status_ok": int(ok.sum()),
        "success": float(success.mean()), "success_all6": float(all6.mean()),
        "mean_max_penetration_mm": 1000 * float(np.mean(rows["max_penetration_m"])),
        "entropy_nats": {"mean": entropy.mean_nats, "std": entropy.std_nats},
        "by_scale": by_scale,
    }
    protocol_json = json.dumps(manifest.inputs.protocol_params)

    tic = time.perf_counter()
    pushed_success, pushed_all6 = relabel(dataset, args.round, rows, moved_back(poses, args.pushed_off_m, hand.id),
                                          manifest.inputs.backend, protocol_json, hand.id)
    summary["pushed_off"] = {"distance_m": args.pushed_off_m, "success": float(pushed_success.mean()),
                             "success_all6": float(pushed_all6.mean()), "wall_s": time.perf_counter() - tic}

    tic = time.perf_counter()
    other_success, other_all6 = relabel(dataset, args.round, rows, poses, args.other_backend, protocol_json, hand.id)
    summary["other_backend"] = {
        "backend": args.other_backend, "success": float(other_success.mean()), "success_all6": float(other_all6.mean()),
        "agreement_success": float((other_success == success).mean()),
        "agreement_success_all6": float((other_all6 == all6).mean()), "wall_s": time.perf_counter() - tic,
    }
    print(json.dumps(summary, indent=2))
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(summary, handle, indent=2)


if __name__ == "__main__":
    main()
