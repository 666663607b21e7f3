"""CPU cost of one diffusion training step of each generator preset (issue 29: the step profile).

For each preset: the networks as ``train_diffusion`` builds them (untrained VAEs: a step's cost does
not depend on the weights), batches of the box fixture's 2048-point cloud and grasps, one torch thread;
the median wall time of forward + backward + Adam over ``--steps`` steps, for the unified draw and,
where the preset has them, for steps at grasp mode's condition (object clean, no per-point
object prediction) and the mean at the preset's default grasp fraction.

    PYTHONPATH=. python benchmarks/profile_gen_step.py --presets cpu,cpu-v2 --steps 20
"""

from __future__ import annotations

import argparse
import json
import statistics
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", default="cpu,cpu-v2")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--device", default="cpu", help="cpu, or cuda for benchmarks/gpu_check.sh")
    args = parser.parse_args()

    import numpy as np
    import torch

    from orchestration.train_gen import DEFAULT_GRASP_FRACTION
    from tests.gen.fixtures import box_with_grasps
    from ugg.gen.codec import LatentCodec, LatentStatistics
    from ugg.gen.config import preset
    from ugg.gen.training import TrainConfig, _DiffusionTraining
    from ugg.hand.registry import get_hand

    if args.device == "cpu":
        torch.set_num_threads(1)
    device = torch.device(args.device)
    obj, poses, anchors = box_with_grasps(args.batch_size)
    batch = {"points": np.broadcast_to(obj.points, (args.batch_size, *obj.points.shape)).astype(np.float32),
             "hand_pose": poses, "anchors": anchors}
    for name in args.presets.split(","):
        config = preset(name)
        codec = LatentCodec(get_hand(config.hand), config.hand_vae if config.uses_hand_vae else None, config.object_vae)
        row = {"preset": name, "device": args.device, "batch_size": args.batch_size}
        for label, fraction in (("unified_ms", 0.0), ("grasp_ms", 1.0)):
            stage = _DiffusionTraining(config, device, codec, TrainConfig(preset=name, grasp_fraction=fraction), {})
            codec.statistics = LatentStatistics.identity(codec.dims())
            model = stage.build().to(device)
            optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
            generator = torch.Generator().manual_seed(0)
            times = []
            for _ in range(args.steps + 2):
                start = time.perf_counter()
                optimizer.zero_grad(set_to_none=True)
                total, _ = stage.loss(model, batch, generator)
                total.backward()
                optimizer.step()
                if device.type == "cuda":
                    torch.cuda.synchronize()
                times.append(time.perf_counter() - start)
            row[label] = round(1000 * statistics.median(times[2:]), 1)
        fraction = DEFAULT_GRASP_FRACTION.get(name, 0.0)
        row["default_grasp_fraction"] = fraction
        row["mean_ms_at_default"] = round((1 - fraction) * row["unified_ms"] + fraction * row["grasp_ms"], 1)
        row["steps_per_s_at_default"] = round(1000 / row["mean_ms_at_default"], 2)
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
