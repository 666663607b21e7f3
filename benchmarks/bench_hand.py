"""Benchmark of the hand model: FK and the signed distance of object points, forward and backward.

The workload of test-time adaptation and of the seed optimizer: a batch of hand
poses, each against an object point cloud, differentiated with respect to the
poses. Prints milliseconds per batch, the median over ``--runs`` timed runs
after one warm-up run.

    PYTHONPATH=. python benchmarks/bench_hand.py [--batch 1024] [--points 2048] [--runs 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from ugg.hand.distance import hand_signed_distance
from ugg.hand.kinematics import forward_kinematics
from ugg.hand.rotations import matrix_to_rot6d
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")


def grasp_like_inputs(batch: int, points: int, dtype: torch.dtype, device: str, seed: int = 0):
    """Random poses (palm near the object, joints within limits) and an object-sized point cloud."""
    rng = np.random.default_rng(seed)
    rotation, _ = np.linalg.qr(rng.normal(size=(batch, 3, 3)))
    poses = np.concatenate(
        [rng.normal(scale=0.05, size=(batch, 3)), matrix_to_rot6d(rotation), rng.uniform(SHADOW.joint_lower, SHADOW.joint_upper, (batch, 22))],
        axis=1,
    )
    direction = rng.normal(size=(points, 3))
    cloud = 0.08 * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    def as_tensor(array):
        return torch.as_tensor(array, dtype=dtype, device=device)
    return as_tensor(poses), as_tensor(cloud)


def milliseconds(step, runs: int, device: str) -> float:
    """Median wall time of ``step()`` in ms over ``runs`` runs after one warm-up."""
    times = []
    for run in range(runs + 1):
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        start = time.perf_counter()
        step()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        if run:
            times.append(1000 * (time.perf_counter() - start))
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--points", type=int, default=2048)
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    poses, cloud = grasp_like_inputs(args.batch, args.points, getattr(torch, args.dtype), args.device)

    def fk_forward():
        with torch.no_grad():
            forward_kinematics(SHADOW, poses)

    def sdf_forward():
        with torch.no_grad():
            hand_signed_distance(SHADOW, poses, cloud)

    def sdf_forward_backward():
        differentiable = poses.clone().requires_grad_()
        hand_signed_distance(SHADOW, differentiable, cloud).relu().sum().backward()

    print(
        f"batch {args.batch} hands x {args.points} points, {args.dtype}, {args.device}, "
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, median of {args.runs} runs"
    )
    for name, step in (
        ("FK forward", fk_forward),
        ("FK + SDF forward", sdf_forward),
        ("FK + SDF forward + backward", sdf_forward_backward),
    ):
        print(f"{name:30s} {milliseconds(step, args.runs, args.device):9.1f} ms/batch")


if __name__ == "__main__":
    main()
