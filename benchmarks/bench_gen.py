"""UGG generator benchmark: grasps per second of ``ugg-v4`` sampling on this CPU.

For one object at one scale, times ``UGGGenerator.sample`` (grasp mode, ``--n``
candidates in blocks of ``--batch-size``, by default one block) for DDPM with the full 200 steps and DDIM at its
50 and its default 20 steps, each without and with test-time adaptation
(the generator's default), at ``--threads`` torch threads (1: a per-core figure, as a Ray worker
with one CPU runs it). Prints, per configuration, the median over
``--repeats`` of grasps per second of wall clock and per second of this
process's CPU time (the second stays meaningful on a machine shared with
other work).

Without ``--checkpoint`` the networks are an untrained ``--preset``
generator: sampling cost does not depend on the weights, but TTA's does a
little (the penetration term differentiates only the object points inside a
hand, and untrained samples are placed anywhere), so report which was used.

    PYTHONPATH=. python benchmarks/bench_gen.py                       # cpu preset, duck at 0.08, 32 grasps
    PYTHONPATH=. python benchmarks/bench_gen.py --checkpoint DIR --repeats 5
    PYTHONPATH=. python benchmarks/bench_gen.py --preset paper --configs ddim-50,ddim-25+tta
    PYTHONPATH=. python benchmarks/bench_gen.py --checkpoint ugg/checkpoints/gen-default --configs seed,ddim-20+tta

The script imports ``ugg`` from the path, so an older revision's sampling is
timed by the same script with that revision's checkout first on the path:

    PYTHONPATH=OLD_TREE python benchmarks/bench_gen.py --checkpoint OLD_TREE/ugg/checkpoints/gen-default
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

#: The default configurations; ``--configs`` also takes any ``SAMPLER-STEPS[+tta[N]]`` (``ddim-25+tta100``).
CONFIGS = ("ddpm-200", "ddpm-200+tta", "ddim-50", "ddim-50+tta", "ddim-20", "ddim-20+tta")


def config_overrides(name: str) -> dict:
    """``UGGGenerator`` overrides for a configuration name ``SAMPLER-STEPS[+tta[N]]``: ``+tta`` is the
    generator's default adaptation (``TTAParams``), ``+ttaN`` N steps of it."""
    from ugg.gen.tta import TTAParams

    sampler, _, rest = name.partition("-")
    steps, _, tta = rest.partition("+")
    tta_steps = 0
    if tta:
        count = tta[len("tta"):]
        if not tta.startswith("tta") or (count and not count.isdigit()):
            steps = ""  # refused below
        tta_steps = int(count) if count.isdigit() else TTAParams().steps
    if sampler not in ("ddpm", "ddim") or not steps.isdigit():
        raise SystemExit(f"unknown configuration {name!r}: expected SAMPLER-STEPS[+tta[N]], e.g. ddim-50+tta")
    return dict(sampler=sampler, steps=int(steps), tta_steps=tta_steps)


def untrained_checkpoint(preset_name: str, directory: Path) -> Path:
    """A ``ugg-generator`` checkpoint of freshly initialised networks (seed 0)."""
    from ugg.gen.codec import LatentCodec
    from ugg.gen.config import preset
    from ugg.gen.denoiser import UViTDenoiser
    from ugg.gen.model import GENERATOR_KIND
    from ugg.gen.training import generator_tensors
    from ugg.hand.registry import get_hand
    from ugg.models.checkpoint import save_checkpoint

    config = preset(preset_name)
    torch.manual_seed(0)
    codec = LatentCodec(get_hand(config.hand), config.hand_vae, config.object_vae).eval()
    denoiser = UViTDenoiser(config.denoiser, get_hand(config.hand)).eval()
    save_checkpoint(directory, generator_tensors(codec, denoiser), {"kind": GENERATOR_KIND, "config": config.to_dict()})
    return directory


def builtin_object(name: str, scale: float):
    """A builtin mesh normalised as the catalogue does, with its seeded 2048 points (no CoACD:
    sampling needs only the points; the mesh itself stands in as the one part)."""
    from ugg.objects.instance import ObjectInstance
    from ugg.objects.mesh import point_seed, prepare_mesh, sample_surface_points
    from ugg.objects.sources import builtin_sources

    source = next(s for s in builtin_sources() if s.name == name)
    mesh = prepare_mesh(source)
    points, normals = sample_surface_points(mesh.vertices, mesh.faces, scale, seed=point_seed(mesh.object_id, scale))
    vertices = mesh.vertices * scale
    return ObjectInstance(mesh.object_id, name, scale, vertices, mesh.faces, ((vertices, mesh.faces),), points, normals)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", help="a ugg-generator checkpoint folder (default: untrained --preset)")
    parser.add_argument("--preset", default="cpu", choices=["tiny", "cpu", "paper"])
    parser.add_argument("--object", default="duck")
    parser.add_argument("--scale", type=float, default=0.08)
    parser.add_argument("--n", type=int, default=32, help="grasps per sample call")
    parser.add_argument("--batch-size", type=int, default=None,
                        help="the generators' batch_size, candidates per block (default: --n, one block a call); "
                             "--n 4 --batch-size 32 is a label round's default draw")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--configs", default=",".join(CONFIGS),
        help=f"comma-separated SAMPLER-STEPS[+tta[N]], or seed (seed-v3 at the same block size, timed alike, so that "
             f"the ratio to it comes from the same run) (default {','.join(CONFIGS)})",
    )
    args = parser.parse_args()

    import ugg
    from ugg.gen.generator import UGGGenerator
    from ugg.seed.generator import SeedGenerator
    from ugg.seed.params import SeedParams

    batch_size = args.batch_size or args.n
    obj = builtin_object(args.object, args.scale)
    with tempfile.TemporaryDirectory() as scratch:
        checkpoint = Path(args.checkpoint) if args.checkpoint else untrained_checkpoint(args.preset, Path(scratch) / "gen")
        rows, preset = [], None
        for name in args.configs.split(","):
            if name == "seed":
                generator = SeedGenerator(SeedParams(batch_size=batch_size), num_threads=args.threads)
            else:
                generator = UGGGenerator(checkpoint, num_threads=args.threads, batch_size=batch_size, **config_overrides(name))
                preset = generator.model.config.preset
            generator.sample(obj, args.n, seed=0)  # warm-up: first-call allocations and caches
            wall, cpu = [], []
            for repeat in range(args.repeats):
                start_wall, start_cpu = time.perf_counter(), time.process_time()
                candidates = generator.sample(obj, args.n, seed=repeat + 1)
                wall.append(time.perf_counter() - start_wall)
                cpu.append(time.process_time() - start_cpu)
            assert np.isfinite(candidates.hand_poses).all()
            row = {
                "config": name,
                "grasps_per_s_wall": round(args.n / statistics.median(wall), 2),
                "grasps_per_cpu_s": round(args.n / statistics.median(cpu), 2),
                "median_wall_s": round(statistics.median(wall), 3),
            }
            rows.append(row)
            print(json.dumps(row), flush=True)
        seed_rates = [row["grasps_per_cpu_s"] for row in rows if row["config"] == "seed"]
        if seed_rates:  # the median of every seed row: list seed more than once to follow the machine's drift
            seed_rate = statistics.median(seed_rates)
            for row in rows:
                row["x_seed"] = round(row["grasps_per_cpu_s"] / seed_rate, 2)
        summary = {
            "checkpoint": str(args.checkpoint or f"untrained {args.preset}"),
            "preset": preset,
            "object": args.object,
            "scale": args.scale,
            "n": args.n,
            "batch_size": batch_size,
            "threads": args.threads,
            "repeats": args.repeats,
            "load_average_1min": round(os.getloadavg()[0], 2),
            "ugg_package": str(Path(ugg.__file__).parent),  # which revision was timed
            "rows": rows,
        }
        print(json.dumps(summary))


if __name__ == "__main__":
    main()
