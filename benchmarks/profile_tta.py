"""Where one grasp-mode block's CPU time goes: the object's encoding and tokens, the DDIM passes,
the decoding, and test-time adaptation with the exact terms (``exact_tta_terms``, the loss as
9be5e5b evaluated it) and with the culled ones (``TTALoss``), by part and by term.

One torch thread, the shipped checkpoint, a built-in object's 2048 points,
one block of ``--n`` DDIM-``--steps`` samples; CPU seconds of this process
(``time.process_time``), so the figures stay per-core on a shared machine.

    PYTHONPATH=. nice -n 10 python benchmarks/profile_tta.py [--object duck --scale 0.08 --n 32 --steps 50]
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from benchmarks.bench_gen import builtin_object
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

clock = time.process_time


def timed_descent(terms_of, pose: torch.Tensor, steps: int) -> dict:
    """``ugg.seed.optimizer.descend``'s loop (Adam, cosine step, TTA's weights) with a clock
    around its forward, backward and Adam parts: CPU seconds for ``steps`` steps."""
    from ugg.gen.tta import TTAParams

    params = TTAParams()
    pose = pose.detach().clone().requires_grad_(True)
    optimizer = torch.optim.Adam([pose], lr=params.learning_rate)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=steps)
    parts = dict(forward=0.0, backward=0.0, adam=0.0)
    start = clock()
    for _ in range(steps):
        a = clock()
        optimizer.zero_grad()
        loss = terms_of(pose).total(params).sum()
        b = clock()
        loss.backward()
        c = clock()
        optimizer.step()
        schedule.step()
        parts["forward"] += b - a
        parts["backward"] += c - b
        parts["adam"] += clock() - c
    return {"total": round(clock() - start, 3), **{k: round(v, 3) for k, v in parts.items()}}


def per_step_ms(functions: dict, pose: torch.Tensor, repeats: int = 20) -> dict:
    """Milliseconds of one forward and backward of each function of the pose (its sum)."""
    pose = pose.detach().clone().requires_grad_(True)
    result = {}
    for name, function in functions.items():
        function(pose).sum().backward()  # warm-up
        start = clock()
        for _ in range(repeats):
            function(pose).sum().backward()
        result[name] = round((clock() - start) / repeats * 1000, 2)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--object", default="duck")
    parser.add_argument("--scale", type=float, default=0.08)
    parser.add_argument("--n", type=int, default=32)
    parser.add_argument("--steps", type=int, default=50, help="DDIM steps")
    parser.add_argument("--tta-steps", type=int, default=100)
    args = parser.parse_args()

    from ugg.gen.diffusion import make_scheduler, sample
    from ugg.gen.generator import _block_generator
    from ugg.gen.tta import TTALoss, exact_tta_terms
    from ugg.generators import make_generator
    from ugg.hand.distance import anchor_distance, hand_placement, pen_sum, placed_anchor_distance, self_penetration

    torch.set_num_threads(1)
    generator = make_generator("ugg")
    model, codec = generator.model, generator.model.codec
    points = torch.tensor(builtin_object(args.object, args.scale).points, dtype=torch.float32)
    report = {"object": args.object, "scale": args.scale, "n": args.n, "ddim_steps": args.steps}

    phases = {}
    for seed in range(3):  # the first call warms caches; the last one is reported
        a = clock()
        object_global, object_local = codec.encode_object(points[None])
        condition = generator._condition(
            args.n, object_global.expand(args.n, -1), object_local.expand(args.n, -1, -1)
        )
        b = clock()
        x = sample(model.denoiser, make_scheduler(model.config.schedule, "ddim"), "grasp", condition,
                   _block_generator(seed, 0), steps=args.steps)
        c = clock()
        poses, anchors = codec.decode_hand(x.hand), codec.decode_anchors(x.anchors)
        phases = {"encode": round(b - a, 4), "ddim": round(c - b, 3), "decode": round(clock() - c, 4)}
    report["phases_cpu_s"] = phases
    with torch.no_grad():
        for name, local in (("object_tokens_all_copies_ms", condition.object_local.contiguous()),
                            ("object_tokens_one_ms", object_local)):
            model.denoiser.object_tokens(local)
            start = clock()
            model.denoiser.object_tokens(local)
            report[name] = round((clock() - start) * 1000, 1)

    loss = TTALoss(SHADOW, points)
    prims = loss.prims
    report["tta_exact_cpu_s"] = timed_descent(lambda p: exact_tta_terms(SHADOW, p, points, anchors), poses, args.tta_steps)
    report["tta_culled_cpu_s"] = timed_descent(lambda p: loss.terms(p, anchors), poses, args.tta_steps)

    def placed(term):
        def evaluate(pose):
            return term(hand_placement(SHADOW, pose, prims))
        return evaluate

    report["exact_per_step_ms"] = per_step_ms({
        "pen_sum": lambda p: pen_sum(SHADOW, p, points),
        "self_penetration": self_penetration,
        "anchor_distance": lambda p: anchor_distance(SHADOW, p, anchors),
    }, poses)
    report["culled_per_step_ms"] = per_step_ms({
        "forward_kinematics": placed(lambda h: h.frames.translation.sum(dim=(1, 2)) + h.frames.rotation.sum(dim=(1, 2, 3))),
        "fk+ObjectPenetration": placed(lambda h: loss.object_penetration.depth_sum(h.translation, h.rotation, h.frames, prims)),
        "fk+HandSelfPenetration": placed(lambda h: loss.hand_self_penetration.depth_sum(h.links, h.frames, prims)),
        "fk+placed_anchor_distance": placed(lambda h: placed_anchor_distance(h, anchors, prims)),
    }, poses)
    start = clock()
    TTALoss(SHADOW, points)
    report["tta_loss_build_ms"] = round((clock() - start) * 1000, 2)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
