"""The discriminator's held-out lift (paper B.4, Fig. 8): fresh candidates for objects it never trained on.

The objects are the checkpoint's own validation split (``config.json`` →
``data_digests.split.validation_objects``), found among the built-in
meshes. Fresh candidates (``--candidates`` per object at ``--scale``) are
drawn by ``--generator`` into a new round of ROOT with ``--disc`` scoring every
one, and all of them are simulated, so both numbers come from the same trials:
the success rate of all m candidates per object, and of the top n by
``disc_score``. Also the AUC of ``disc_score`` on these fresh rows.

    PYTHONPATH=. python benchmarks/bench_disc_lift.py --root ROOT --disc CHECKPOINT --round 9 --json out.json

``--rescore`` reuses an existing round of fresh candidates (labelled earlier,
e.g. for another checkpoint) and scores its rows with ``--disc`` here, so two
discriminators are compared on the very same candidates and trials; every
object of that round must be held out of ``--disc``'s training. It only reads
ROOT. An evaluation's dataset (``ROOT/evals/NAME``, round 0) is such a round:

    PYTHONPATH=. python benchmarks/bench_disc_lift.py --root ROOT/evals/seed-heldout --round 0 --rescore \
        --disc CHECKPOINT --candidates 32 --keep 24

The top n are taken per (object, scale), as ``label --disc --keep`` and
``eval --disc`` take them (one scale: per object).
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
    parser.add_argument("--rescore", action="store_true",
                        help="score an existing round's rows with --disc instead of labelling a new one")
    options = parser.parse_args()

    from sklearn.metrics import roc_auc_score

    from ugg.conventions import scale_key
    from ugg.disc.scoring import top_n_per_group
    from workers.dataset import Dataset

    config = json.loads((Path(options.disc) / "config.json").read_text())
    held_out = set(config["data_digests"]["split"]["validation_objects"])
    dataset = Dataset.open(options.root)
    catalogue = dataset.catalogue(["object_id", "source"]).to_pylist()
    if not options.rescore:
        _label_fresh_round(options, {row["source"] for row in catalogue if row["object_id"] in held_out})
    columns = ["object_id", "scale", "success", "success_all6", "disc_score", "status"]
    rows = dataset.grasps([options.round], columns).to_pylist()
    rows = [r for r in rows if r["status"] == "ok"]
    assert {r["object_id"] for r in rows} <= held_out, "a fresh row of an object the discriminator trained on"
    scores = _rescore(dataset, options) if options.rescore else np.array([r["disc_score"] for r in rows])
    groups = [(r["object_id"], scale_key(r["scale"])) for r in rows]
    kept = top_n_per_group(scores, groups, options.keep)
    result = {"held_out_objects": len({r["object_id"] for r in rows}), "groups": len(set(groups)), "rows": len(rows)}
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


def _label_fresh_round(options, sources: set[str]) -> None:
    """Label ``--candidates`` fresh candidates per held-out mesh into round ``--round``, scored by ``--disc``."""
    from ugg.objects.sources import builtin_sources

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


def _rescore(dataset, options) -> np.ndarray:
    """``--disc``'s scores of the round's error-free rows, in the reader's row order."""
    import pyarrow.compute as pc

    from ugg.disc.model import load_discriminator
    from ugg.disc.scoring import score
    from workers.training_data import GraspSource

    model, _ = load_discriminator(options.disc)
    source = GraspSource(dataset, [options.round], with_normals=model.config.needs_normals)
    order = dataset.grasps([options.round], ["grasp_id"], pc.field("status") == "ok").column("grasp_id").to_pylist()
    by_id = {}
    for batch in source.batches(256):
        for grasp_id, value in zip(batch["grasp_id"], score(model, batch["points"], batch["hand_pose"], batch["anchors"], batch["anchor_mask"], normals=batch.get("normals"))):
            by_id[grasp_id] = float(value)
    return np.array([by_id[g] for g in order])


if __name__ == "__main__":
    main()
