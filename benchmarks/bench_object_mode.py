"""Object mode on held-out grasps: how close is the object a generator dreams up for a hand to the real one?

For ``--rows`` successful grasps of the held-out objects of ROOT's rounds (seeded draw), each
generator spec samples the object in ``object`` mode from the hand pose (``UGGGenerator.objects``,
the same torch seed for every spec), and the symmetric Chamfer distance (``ugg.gen.object_vae.
chamfer_distance``, millimetres) to the grasp's own catalogue cloud is averaged. Two references
on the same rows: the Chamfer distance between each true cloud and the true cloud of another
(shuffled) row, which a generator that ignores the hand scores, and the held-out object VAE round trip
is in each checkpoint's metrics (train-gen's log).

    PYTHONPATH=. python benchmarks/bench_object_mode.py --root ROOT --held-out ID,ID --specs "ugg;ugg:DIR" --rows 64
"""

from __future__ import annotations

import argparse
import json


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", required=True)
    parser.add_argument("--held-out", required=True, help="object ids, comma-separated")
    parser.add_argument("--specs", required=True, help="generator specs separated by ';'")
    parser.add_argument("--rows", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    import numpy as np
    import torch

    from ugg.gen.object_vae import chamfer_distance
    from ugg.generators import make_generator
    from workers.dataset import Dataset
    from workers.training_data import GraspSource

    torch.set_num_threads(1)
    source = GraspSource(Dataset.open(args.root), None, only_successful=True, objects=frozenset(args.held_out.split(",")))
    batch = next(source.batches(args.rows, seed=args.seed))
    poses, clouds = torch.as_tensor(batch["hand_pose"]), batch["points"]
    shuffled = np.random.default_rng(args.seed).permutation(len(clouds))
    other = [chamfer_distance(clouds[i], clouds[j]) for i, j in enumerate(shuffled) if i != j]
    print(json.dumps({"reference": "another row's true cloud", "rows": len(other), "chamfer_mm": 1000 * float(np.mean(other))}))
    for spec in args.specs.split(";"):
        generator = make_generator(spec)
        points, _ = generator.objects(poses, torch.Generator().manual_seed(args.seed))
        distances = [chamfer_distance(clouds[i], points[i].numpy()) for i in range(len(clouds))]
        print(json.dumps({"spec": spec, "rows": len(distances), "chamfer_mm": 1000 * float(np.mean(distances)),
                          "median_mm": 1000 * float(np.median(distances))}), flush=True)


if __name__ == "__main__":
    main()
