"""Benchmark of the physics discriminator: training samples/s and scoring rows/s on this CPU.

A training step is forward, cross-entropy, backward and an AdamW step on a
batch of ``--batch`` rows, ``--rows-per-cloud`` rows sharing each object cloud
of ``--points`` points (as rows of one (object, scale) do). It is timed twice:
with the FPS + kNN grouping computed in the step ("fresh", the first epoch)
and taken from the grouping cache ("cached", every later epoch, as
``ugg.disc.train`` does). Scoring is ``ugg.disc.scoring.score`` on ``--batch``
candidates of one object. Each figure is the median over ``--runs`` timed runs
after one warm-up run.

    PYTHONPATH=. python benchmarks/bench_disc.py [--threads 1] [--batch 64] [--points 2048] [--runs 7]
        [--model '{"width": 128}']
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from ugg.disc.model import DiscriminatorConfig, PhysicsDiscriminator, discriminator_loss
from ugg.disc.scoring import score
from ugg.hand.rotations import matrix_to_rot6d
from ugg.models.pointcloud import GroupingCache
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")


def discriminator_inputs(batch: int, points: int, rows_per_cloud: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """Object-sized spherical clouds with their outward normals, poses with the palm near them, anchors on them,
    coin-flip labels."""
    rng = np.random.default_rng(seed)
    n_clouds = -(-batch // rows_per_cloud)
    direction = rng.normal(size=(n_clouds, points, 3))
    normals = direction / np.linalg.norm(direction, axis=2, keepdims=True)
    clouds = rng.uniform(0.06, 0.15, (n_clouds, 1, 1)) * normals
    cloud_of_row = np.arange(batch) // rows_per_cloud
    rotation, _ = np.linalg.qr(rng.normal(size=(batch, 3, 3)))
    poses = np.concatenate(
        [
            rng.normal(scale=0.1, size=(batch, 3)),
            matrix_to_rot6d(rotation),
            rng.uniform(SHADOW.joint_lower, SHADOW.joint_upper, (batch, 22)),
        ],
        axis=1,
    )
    anchors = clouds[cloud_of_row[:, None], rng.integers(0, points, (batch, 5))]
    return {
        "points": torch.as_tensor(clouds[cloud_of_row], dtype=torch.float32),
        "normals": torch.as_tensor(normals[cloud_of_row], dtype=torch.float32),
        "hand_pose": torch.as_tensor(poses, dtype=torch.float32),
        "anchors": torch.as_tensor(anchors, dtype=torch.float32),
        "anchor_mask": torch.ones(batch, dtype=torch.bool),
        "label": torch.as_tensor(rng.integers(0, 2, batch), dtype=torch.int64),
    }


def median_seconds(function, runs: int) -> float:
    function()
    times = []
    for _ in range(runs):
        started = time.perf_counter()
        function()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--points", type=int, default=2048)
    parser.add_argument("--rows-per-cloud", type=int, default=8)
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--model", default="{}", help="DiscriminatorConfig fields as JSON")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = DiscriminatorConfig.with_overrides(json.loads(args.model))
    model = PhysicsDiscriminator(config)
    optimizer = torch.optim.AdamW(model.parameters())
    inputs = discriminator_inputs(args.batch, args.points, args.rows_per_cloud)
    cache = GroupingCache(model.group)

    def step(cached: bool) -> None:
        grouping = cache(inputs["points"]) if cached else None
        logits = model(
            inputs["points"], inputs["hand_pose"], inputs["anchors"], inputs["anchor_mask"], grouping=grouping,
            normals=inputs["normals"],
        )
        loss = discriminator_loss(logits, inputs["label"])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    fresh = median_seconds(lambda: step(False), args.runs)
    cached = median_seconds(lambda: step(True), args.runs)
    one_cloud = inputs["points"][0].numpy()
    scoring = median_seconds(
        lambda: score(
            model, one_cloud, inputs["hand_pose"], inputs["anchors"], normals=inputs["normals"][0].numpy(),
            batch_size=args.batch,
        ),
        args.runs,
    )
    parameters = sum(parameter.numel() for parameter in model.parameters())
    print(
        f"threads {args.threads}, batch {args.batch}, {args.points} points, {args.rows_per_cloud} rows per cloud, "
        f"model {json.dumps(config.to_dict(), sort_keys=True)} ({parameters} parameters)"
    )
    print(f"train step, fresh grouping : {1000 * fresh:7.1f} ms  {args.batch / fresh:7.1f} samples/s")
    print(f"train step, cached grouping: {1000 * cached:7.1f} ms  {args.batch / cached:7.1f} samples/s")
    print(f"score, one object          : {1000 * scoring:7.1f} ms  {args.batch / scoring:7.1f} rows/s")


if __name__ == "__main__":
    main()
