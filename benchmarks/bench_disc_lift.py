"""The discriminator's held-out lift (paper B.4, Fig. 8): fresh candidates for objects it never trained on.

The objects are the checkpoint's own validation split (``config.json`` →
``data_digests.split.validation_objects``), found among the built-in
meshes. Fresh candidates (``--candidates`` per object at ``--scale``) are
drawn by ``--generator`` into a new round of ROOT with ``--disc`` scoring every
one, and all of them are simulated, so both numbers come from the same trials:
the success rate of all m candidates per object, and of the top n by
``disc_score``. Also the AUC of ``disc_score`` on these fresh rows.

    PYTHONPATH=. python benchmarks/bench_disc_lift.py --root ROOT --disc CHECKPOINT --round 9 --json out.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", required=True)
    parser.add_argument("--disc", required=True, help="the checkpoint folder")
    parser.add_argument("--round", type=int, required=True, help="a new round index of ROOT for the fresh candidates")
    parser.add_argument("--candidates", type=int, default=40, help="m: candidates per held-out object")
    parser.add_argument("--keep", type=int, default=30, help="n: the top n of m by disc_score")
    parser.add_argument("--scale", default="0.1")
    parser.add_argument("--generator", default="seed")
    parser.add_argument("--seed", type=int, default=1, help="round seed (another than the training rounds')")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", type=Path)
    options = parser.parse_args()

    from sklearn.metrics import roc_auc_score

    from ugg.disc.scoring import top_n_per_group
    from ugg.objects.sources import builtin_sources
    from workers.dataset import Dataset

    config = json.loads((Path(options.disc) / "config.json").read_text())
    held_out = set(config["data_digests"]["split"]["validation_objects"])
    dataset = Dataset.open(options.root)
    catalogue = dataset.catalogue(["object_id", "source"]).to_pylist()
    sources = {row["source"] for row in catalogue if row["object_id"] in held_out}
    paths = {s.uri: s for s in builtin_sources()}
    with tempfile.TemporaryDirectory(prefix="disc-lift-") as folder:
        for uri in sorted(sources):
            if uri in paths:  # a link per held-out mesh: the same bytes, so the same object ids
                source = paths[uri]
                link = Path(folder) / f"{source.name.replace('/', '_')}{Path(source.path).suffix}"
                link.symlink_to(source.path)
        subprocess.run(
            [sys.executable, "-m", "pipeline.cli", "--quiet", "label", "--root", options.root, "--round", str(options.round),
             "--objects", folder, "--generator", options.generator, "--scales", options.scale,
             "--candidates-per-object", str(options.candidates), "--seed", str(options.seed), "--disc", options.disc,
             "--shards", "8", "--workers", str(options.workers)],
            check=True,
        )
    rows = dataset.grasps([options.round], ["object_id", "success", "success_all6", "disc_score", "status"]).to_pylist()
    rows = [r for r in rows if r["status"] == "ok"]
    assert {r["object_id"] for r in rows} <= held_out, "a fresh row of an object the discriminator trained on"
    scores = np.array([r["disc_score"] for r in rows])
    kept = top_n_per_group(scores, [r["object_id"] for r in rows], options.keep)
    result = {"held_out_objects": len({r["object_id"] for r in rows}), "rows": len(rows)}
    for label in ("success", "success_all6"):
        labels = np.array([r[label] for r in rows], dtype=float)
        result[label] = {
            f"all_{options.candidates}": float(labels.mean()),
            f"top_{options.keep}": float(labels[kept].mean()),
            "lift_points": 100 * float(labels[kept].mean() - labels.mean()),
            "auc": float(roc_auc_score(labels, scores)) if 0 < labels.sum() < len(labels) else None,
        }
    print(json.dumps(result, indent=2))
    if options.json:
        options.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
