"""Ship a trained generator: write it in fp16 and measure what fp16 changes.

Samples the same grasps (grasp mode, same seeds, ``--sampler``/``--steps``,
with and without TTA) from the fp32 checkpoint and from its fp16 export, on
the point clouds of ``--objects`` (object ids of ROOT's catalogue; default:
the checkpoint's own held-out objects), and records the largest and mean
differences of translation (mm), joint angles (rad) and contact anchors (mm)
in the export's ``config.json`` under ``fp16_check``. ``--metrics FILE``
(e.g. an ``eval.json``) is merged in under ``measured``.

    PYTHONPATH=. python benchmarks/export_generator.py --source DIR --target ugg/checkpoints/gen-default --root ROOT
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def _samples(directory: str, objects: list, tta_steps: int, sampler: str, steps: int, count: int):
    from ugg.gen.generator import UGGGenerator

    generator = UGGGenerator(directory, sampler=sampler, steps=steps, tta_steps=tta_steps, batch_size=count)
    poses, anchors = [], []
    for index, obj in enumerate(objects):
        pose, anchor = generator.grasps(torch.tensor(obj.points, dtype=torch.float32), torch.Generator().manual_seed(index),
                                        count, mesh=(obj.vertices, obj.faces),
                                        normals=torch.tensor(obj.normals, dtype=torch.float32))
        poses.append(pose.numpy())
        anchors.append(anchor.numpy())
    return np.concatenate(poses), np.concatenate(anchors)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--source", required=True, help="the trained (fp32) generator folder")
    parser.add_argument("--target", required=True, help="where the fp16 export goes")
    parser.add_argument("--root", required=True, help="the dataset root whose catalogue holds the clouds")
    parser.add_argument("--objects", default=None, help="comma-separated object ids (default: the held-out ones)")
    parser.add_argument("--count", type=int, default=8, help="grasps per cloud")
    parser.add_argument("--sampler", default="ddim")
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--metrics", type=Path, default=None, help="a JSON file merged into config.json as 'measured'")
    options = parser.parse_args()

    import pyarrow.compute as pc

    from ugg.conventions import POSE_JOINTS, POSE_TRANSLATION
    from ugg.gen.model import export_half
    from workers.catalogue import load_instance, object_refs
    from workers.dataset import Dataset

    torch.set_num_threads(1)
    source_config = json.loads((Path(options.source) / "config.json").read_text())
    objects = options.objects.split(",") if options.objects else source_config["data_digests"]["split"]["validation_objects"]
    dataset = Dataset.open(options.root)
    clouds = [load_instance(dataset.root.uri, ref)
              for ref in object_refs(dataset.catalogue(None, pc.field("object_id").isin(objects)))]
    check: dict = {"objects": sorted(set(objects)), "clouds": len(clouds), "grasps_per_cloud": options.count,
                   "sampler": options.sampler, "steps": options.steps}
    extra = {"fp16_check": check}
    if options.metrics is not None:
        extra["measured"] = json.loads(options.metrics.read_text())
    export_half(options.source, options.target, extra)  # written first so the fp16 weights can be sampled
    for tta_steps in (0, 100):
        full = _samples(options.source, clouds, tta_steps, options.sampler, options.steps, options.count)
        half = _samples(options.target, clouds, tta_steps, options.sampler, options.steps, options.count)
        translation = 1000 * np.linalg.norm(full[0][:, POSE_TRANSLATION] - half[0][:, POSE_TRANSLATION], axis=-1)
        joints = np.abs(full[0][:, POSE_JOINTS] - half[0][:, POSE_JOINTS])
        anchors = 1000 * np.linalg.norm(full[1] - half[1], axis=-1)
        check[f"tta_{tta_steps}"] = {
            "translation_mm": {"max": float(translation.max()), "mean": float(translation.mean())},
            "joints_rad": {"max": float(joints.max()), "mean": float(joints.mean())},
            "anchors_mm": {"max": float(anchors.max()), "mean": float(anchors.mean())},
        }
    document = export_half(options.source, options.target, extra)
    print(json.dumps({"weights_sha256": document["weights_sha256"], "fp16_check": check}, indent=2))


if __name__ == "__main__":
    main()
