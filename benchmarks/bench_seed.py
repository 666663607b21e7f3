"""Seed generator benchmark: grasp quality in the gravity trials, and grasps per second.

For every object of ``--objects`` at every scale of ``--scales``, samples
``--candidates`` grasps with the seed generator (default params unless
``--generator seed:KEY=VALUE,...`` overrides them), labels them with the trial backend (``--backend``; ``none``
skips the trials) and prints, over all grasps:

- success and success_all6 rates (DESIGN §4), and the mean max penetration;
- the joint-angle entropy (DESIGN §7: 100 bins over each joint's range, natural
  log; mean and std over the 22 joints);
- grasps per second of the sampling alone, on each worker's wall clock and per second of
  this process's CPU time (the second stays meaningful on a machine shared with
  other work; both at the generator's thread count, ``--threads``).

Objects are catalogued into ``--root`` first, as ``ugg-pipeline objects add``
does (normalisation, CoACD parts, seeded surface points; cached objects are
skipped), and loaded as a labelling worker loads them, so the generator and
the trials see the objects a round would give them. The wall time excludes
the cataloguing.

    PYTHONPATH=. python benchmarks/bench_seed.py --workers 2           # builtin:16, five scales, 32 each
    PYTHONPATH=. python benchmarks/bench_seed.py --objects builtin:4 --scales 0.08 --backend none
    PYTHONPATH=. python benchmarks/bench_seed.py --generator seed:iterations=300,optimizer.restarts=3
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from ugg.conventions import POSE_JOINTS, SCALES
from ugg.objects.instance import ObjectInstance
from ugg.hand.registry import get_hand


def joint_angle_entropy(joints: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[float, float]:
    """Mean and std over joints of the entropy (nats) of each joint's histogram over its range
    (``ugg.metrics.entropy``, the one definition: DESIGN §7)."""
    from ugg.metrics.entropy import joint_angle_entropy as entropy

    result = entropy(joints, lower, upper)
    return result.mean_nats, result.std_nats


def catalogue(spec: str, scales: list[float], root_uri: str) -> list[str]:
    """Catalogue ``spec`` at ``scales`` into ``root_uri`` as ``ugg-pipeline objects add`` does
    (cached objects are skipped); the source URIs, in the spec's order."""
    from orchestration.catalogue import add_objects
    from orchestration.runner import InlineRunner
    from ugg.objects.sources import resolve_objects

    add_objects(root_uri, spec, runner=InlineRunner(), scales=tuple(scales))
    return [source.uri for source in resolve_objects(spec)]


def catalogued_instances(root_uri: str, source_uri: str, scales: list[float]) -> list[ObjectInstance]:
    """The catalogued instances of one source at ``scales``, as a labelling worker loads them."""
    import pyarrow.compute as pc

    from ugg.conventions import scale_key
    from workers.catalogue import load_instance, object_refs
    from workers.dataset import Dataset

    wanted = {scale_key(scale) for scale in scales}
    refs = [ref for ref in object_refs(Dataset.open(root_uri).catalogue(None, pc.field("source") == source_uri))
            if ref.key[1] in wanted]
    return [load_instance(root_uri, ref) for ref in sorted(refs, key=lambda r: r.scale)]


def make_seed_generator(spec: str, threads: int, hand: str = "shadow"):
    """The seed generator of ``spec`` (the CLI's ``--generator`` form) for ``hand`` on ``threads`` torch threads."""
    from ugg.generators.registry import make_generator
    from ugg.seed import SeedGenerator

    generator = make_generator(spec, hand)
    if not isinstance(generator, SeedGenerator):
        raise SystemExit(f"--generator {spec!r}: this benchmark measures the seed generator")
    return SeedGenerator(generator.params, num_threads=threads, hand=hand)


def run_object(args: argparse.Namespace, source_uri: str) -> tuple[list[dict], list[np.ndarray]]:
    """Sample and label one catalogued source at every scale (one worker's task)."""
    import torch

    from ugg.hand.distance import max_penetration

    # The generator sets its own threads for a call; this covers the penetration and the trials.
    torch.set_num_threads(args.threads)
    generator = make_seed_generator(args.generator, args.threads, args.hand)
    backend = None
    if args.backend != "none":
        from workers.trials import GravityProtocol, make_backend

        protocol = GravityProtocol()
        if args.density is not None:
            protocol = dataclasses.replace(protocol, object_density_kg_m3=args.density)
        backend = make_backend(args.backend, protocol, hand=args.hand)
    rows, poses_of_rows = [], []
    for obj in catalogued_instances(args.root, source_uri, [float(s) for s in args.scales.split(",")]):
        tic, cpu_tic = time.perf_counter(), time.process_time()
        candidates = generator.sample(obj, args.candidates, args.seed)
        row = {
            "object": obj.name,
            "scale": obj.scale,
            "sample_s": time.perf_counter() - tic,
            "sample_cpu_s": time.process_time() - cpu_tic,
        }
        poses = candidates.hand_poses
        poses_of_rows.append(poses)
        with torch.no_grad():
            penetration = max_penetration(get_hand(args.hand), 
                torch.as_tensor(poses, dtype=torch.float64), torch.tensor(obj.points, dtype=torch.float64)
            )
        row["max_penetration_m"] = float(penetration.mean())
        if backend is not None:
            labels = backend.run(obj, poses)
            row.update(success=float(np.mean(labels.success)), success_all6=float(np.mean(labels.success_all6)))
        print(
            f"{obj.name:>14} {obj.scale:.2f}  {row['sample_s']:6.1f} s  pen {row['max_penetration_m'] * 1000:5.2f} mm"
            + (f"  success {row['success']:.2f}  all6 {row['success_all6']:.2f}" if backend is not None else ""),
            flush=True,
        )
        rows.append(row)
    return rows, poses_of_rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--objects", default="builtin:16")
    parser.add_argument("--hand", default="shadow", help="the registered hand (ugg.hand.registry) the seed optimises")
    parser.add_argument("--scales", default=",".join(str(s) for s in SCALES))
    parser.add_argument("--candidates", type=int, default=32, help="grasps per (object, scale)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--generator", default="seed", help="a seed spec, as label's: seed:iterations=300,optimizer.restarts=3")
    parser.add_argument("--threads", type=int, default=1, help="torch threads of each worker's generator")
    parser.add_argument("--workers", type=int, default=1, help="processes, one object (all its scales) at a time each")
    parser.add_argument("--backend", default="sapien", help="trial backend, or 'none' for geometry only")
    parser.add_argument(
        "--density", type=float, help="object density of the trials, kg/m³ (default: the protocol's)"
    )
    parser.add_argument("--root", default=None, help="dataset root the objects are catalogued in (default: a new temp folder)")
    parser.add_argument("--json", type=Path, help="write the per-(object, scale) rows and the summary here")
    parser.add_argument("--poses", type=Path, help="write every grasp's hand pose here (.npz, in the rows' order)")
    args = parser.parse_args()
    if args.root is None:
        import tempfile

        args.root = tempfile.mkdtemp(prefix="bench-seed-")

    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context


    generator = make_seed_generator(args.generator, args.threads, args.hand)
    print(f"{generator.id} {generator.params_json()} threads={args.threads} workers={args.workers}", flush=True)
    sources = catalogue(args.objects, [float(s) for s in args.scales.split(",")], args.root)
    tic = time.perf_counter()
    if args.workers == 1:
        results = [run_object(args, source) for source in sources]
    else:
        # spawn: a fork would copy torch's and PhysX's thread pools in an unusable state.
        with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
            results = list(pool.map(run_object, [args] * len(sources), sources))
    wall = time.perf_counter() - tic
    rows = [row for object_rows, _ in results for row in object_rows]
    poses = np.concatenate([row_poses for _, object_poses in results for row_poses in object_poses])
    joints = poses[:, POSE_JOINTS]

    grasps = len(rows) * args.candidates
    hand = get_hand(args.hand)
    entropy_mean, entropy_std = joint_angle_entropy(joints, hand.joint_lower, hand.joint_upper)
    summary = {
        "grasps": grasps,
        "workers": args.workers,
        "threads_per_worker": args.threads,
        "wall_s": wall,
        # Per worker: sampling alone, on its wall clock and on its own CPU time.
        "grasps_per_s_per_worker": grasps / sum(r["sample_s"] for r in rows),
        "grasps_per_cpu_s": grasps / sum(r["sample_cpu_s"] for r in rows),
        "max_penetration_mm": float(np.mean([r["max_penetration_m"] for r in rows])) * 1000,
        "joint_entropy_mean": entropy_mean,
        "joint_entropy_std": entropy_std,
    }
    if args.backend != "none":
        summary["success"] = float(np.mean([r["success"] for r in rows]))
        summary["success_all6"] = float(np.mean([r["success_all6"] for r in rows]))
    # Per scale: a hand of fixed size finds small objects easier than large ones.
    summary["per_scale"] = {
        f"{scale:g}": {
            key: float(np.mean([r[key] for r in rows if r["scale"] == scale]))
            for key in ("success", "success_all6", "max_penetration_m")
            if key in rows[0]
        }
        for scale in sorted({r["scale"] for r in rows})
    }
    print(json.dumps(summary, indent=1))
    if args.json:
        args.json.write_text(
            json.dumps({"generator": generator.id, "params": generator.params_dict(), "rows": rows, "summary": summary}, indent=1)
        )
    if args.poses:
        np.savez(args.poses, hand_poses=poses)


if __name__ == "__main__":
    main()
