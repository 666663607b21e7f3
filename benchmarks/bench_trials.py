"""Six-direction gravity trials per second per core, per backend, on the DexGraspNet sample.

    PYTHONPATH=. python benchmarks/bench_trials.py [--every 1] [--repeats 3] [--backends sapien-gravity-v2 ...]
    PYTHONPATH=. python benchmarks/bench_trials.py --sweep --every 2 \
        --variant v1=gravity-6dir-v1 --variant "arm+32=gravity-6dir-v2:solver_position_iterations=32" ...

Per backend and repeat, labels every ``--every``-th grasp of the sample with a
fresh backend and measures, in CPU seconds of this process (the engines and
torch run on one thread, so CPU seconds are core seconds and other load on the
machine does not count):

- ``trials/s/core``: candidates (six directions each) per CPU second, everything
  included (squeeze and penetration, scene building, stepping, reads);
- ``engine steps/s``: physics steps per CPU second spent inside the engine's
  ``step`` alone, the raw step rate of the same scenes; ``engine share`` is that
  time over the total, so what lies outside the engine is visible;
- ``prepare share``: the share of the squeeze and penetration (torch);
- for backends whose early stop can be checked against the full protocol
  (``--full-check``), the fraction of ``dir_held``, ``success`` and
  ``success_all6`` labels equal to those of the full protocol (early stop off);
- the agreement between every two backends: the fraction of equal labels on
  the grasps and on the same grasps pushed 1-3 cm off (``calibration.pushed_off``),
  and each backend's rate over the first one's, per repeat and their median
  (the repeats interleave the backends, so each ratio is of runs side by side).

Prints a Markdown table of medians over the repeats and the labels' success
rates; ``--json`` writes all numbers.

``--sweep``: one SAPIEN run per ``--variant NAME=PROTOCOL_ID[:FIELD=VALUE,...]``
(values as JSON: ``true``, ``16``, ``0.002``), each labelling the grasps, the
same grasps pushed 1-3 cm off and moved 10 cm back (the negative control: no
finger reaches the object), and printing one table row: success, all six,
trials/s/core on the grasps, the controls' success, and the share of grasps
whose labels equal the first variant's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np


def _label_all(backend, sets, every: int):
    import workers.trials.prepare as prepare

    clock = {"engine_s": 0.0, "steps": 0, "prepare_s": 0.0}
    original_prepare = prepare.prepare_candidates

    def timed_prepare(*args, **kwargs):
        tic = time.process_time()
        try:
            return original_prepare(*args, **kwargs)
        finally:
            clock["prepare_s"] += time.process_time() - tic

    prepare.prepare_candidates = timed_prepare
    try:
        labels, n = [], 0
        tic = time.process_time()
        for calibration in sets:
            poses = calibration.poses[::every]
            engine = backend.engine_for(calibration.obj)
            _time_steps(engine, clock)
            labels.append(backend.run(calibration.obj, poses))
            n += len(poses)
        total = time.process_time() - tic
    finally:
        prepare.prepare_candidates = original_prepare
    return labels, n, total, clock


def _time_steps(engine, clock) -> None:
    """Wrap the engine's ``step`` (once) so that its CPU time and step count accumulate in ``clock``."""
    if getattr(engine, "_bench_wrapped", False):
        engine._bench_clock = clock
        return
    step = engine.step

    def timed_step(count):
        tic = time.process_time()
        step(count)
        engine._bench_clock["engine_s"] += time.process_time() - tic
        # One slot (asserted in main): the loop steps only while a trial is in it.
        engine._bench_clock["steps"] += count

    engine._bench_clock = clock
    engine.step = timed_step
    engine._bench_wrapped = True


def _rates(labels) -> dict:
    if not labels:
        return {"success": math.nan, "success_all6": math.nan, "dir_held": math.nan, "errors": 0}
    cat = lambda name: np.concatenate([np.asarray(getattr(label, name)) for label in labels])  # noqa: E731
    return {
        "success": float(cat("success").mean()),
        "success_all6": float(cat("success_all6").mean()),
        "dir_held": float(cat("dir_held").mean()),
        "errors": int((cat("status") != "ok").sum()),
    }


def _agreement(labels, reference) -> dict:
    out = {}
    for name in ("dir_held", "success", "success_all6"):
        a = np.concatenate([np.asarray(getattr(label, name)) for label in labels])
        b = np.concatenate([np.asarray(getattr(label, name)) for label in reference])
        out[name] = float((a == b).mean())
    return out


def parse_variant(text: str):
    """``NAME=PROTOCOL_ID[:FIELD=VALUE,...]`` → (name, protocol), values parsed as JSON."""
    from workers.trials import protocol_by_id

    name, _, spec = text.partition("=")
    protocol_id, _, changes = spec.partition(":")
    fields = {}
    for item in filter(None, changes.split(",")):
        key, _, value = item.partition("=")
        fields[key] = json.loads(value)
    return name, protocol_by_id(protocol_id, **fields)


def _cat(labels, name: str) -> np.ndarray:
    return np.concatenate([np.asarray(getattr(label, name)) for label in labels])


def sweep(args, sets) -> dict:
    """One SAPIEN run per variant on the grasps and both controls; prints a Markdown table."""
    from workers.trials import make_backend
    from workers.trials.calibration import moved_back, pushed_off

    grasps = [dataclasses.replace(s, poses=s.poses[::args.every]) for s in sets]
    pushed = [dataclasses.replace(s, poses=pushed_off(s.poses, seed)) for seed, s in enumerate(grasps)]
    back = [dataclasses.replace(s, poses=moved_back(s.poses, 0.10)) for s in grasps]
    variants = [parse_variant(spec) for spec in args.variant]
    rates: dict[str, list[float]] = {name: [] for name, _ in variants}
    results, first = {}, None
    # Repeats interleave the variants, so a change of machine load spreads over all of them.
    for repeat in range(args.repeats):
        for name, protocol in variants:
            backend = make_backend("sapien", protocol)
            assert backend.slots == 1, "the step count assumes one trial in flight"
            labels, n, total, clock = _label_all(backend, grasps, 1)
            rates[name].append(n / total)
            if repeat:
                backend.close()
                continue
            pushed_labels = [backend.run(s.obj, s.poses) for s in pushed] if args.controls else []
            back_labels = [backend.run(s.obj, s.poses) for s in back] if args.controls else []
            backend.close()
            first = first or labels
            results[name] = {
                "protocol": json.loads(protocol.to_json()),
                "backend": backend.name,
                "candidates": n,
                "steps_per_trial": clock["steps"] / n,
                "rates": _rates(labels),
                "pushed_off": _rates(pushed_labels),
                "moved_back_10cm": _rates(back_labels),
                "agreement_with_first": _agreement(labels, first),
                "labels": {key: _cat(labels, key).tolist() for key in ("success", "success_all6")},
                "max_penetration_m": _cat(labels, "max_penetration_m").tolist(),
                "dir_held": _cat(labels, "dir_held").tolist(),
                "dir_contact": _cat(labels, "dir_contact").tolist(),
                "dir_displacement_m": _cat(labels, "dir_displacement_m").tolist(),
                "scale": np.concatenate([np.full(len(s.poses), s.obj.scale) for s in grasps]).tolist(),
            }
            print(f"{name}: {json.dumps({k: results[name][k] for k in ('rates', 'pushed_off', 'moved_back_10cm')})}",
                  file=sys.stderr, flush=True)
    print(f"| variant | success | success_all6 | trials/s/core (median of {args.repeats}) | physics steps/candidate "
          "| pushed off 1-3 cm: success | moved back 10 cm: success | labels = first row's (success, all6, dir_held) |")
    print("|---|---|---|---|---|---|---|---|")
    for name, row in results.items():
        row["trials_per_s_core"] = statistics.median(rates[name])
        row["trials_per_s_core_runs"] = rates[name]
        same = row["agreement_with_first"]
        print(f"| {name} | {row['rates']['success']:.1%} | {row['rates']['success_all6']:.1%} | "
              f"{row['trials_per_s_core']:.2f} | {row['steps_per_trial']:.0f} | {row['pushed_off']['success']:.1%} | "
              f"{row['moved_back_10cm']['success']:.1%} | {same['success']:.3f}, {same['success_all6']:.3f}, "
              f"{same['dir_held']:.3f} |", flush=True)
    return results


def main(argv=None) -> int:
    import torch

    from ugg.reference_data import DEXGRASPNET_SAMPLE
    from workers.trials import make_backend
    from workers.trials.calibration import load_dexgraspnet_sample, pushed_off

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--backends", nargs="+", default=["sapien-gravity-v2", "pybullet-gravity-v2"])
    parser.add_argument("--every", type=int, default=1, help="label every n-th grasp of the sample")
    parser.add_argument("--start", type=int, default=0,
                        help="skip the first START grasps of each (object, scale) before taking every n-th")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--full-check", nargs="*", default=["sapien-gravity-v1", "sapien-gravity-v2"],
                        help="backends whose early-stop labels are compared with the full protocol")
    parser.add_argument("--sweep", action="store_true", help="run the --variant protocols in SAPIEN instead")
    parser.add_argument("--variant", action="append", default=[],
                        help="NAME=PROTOCOL_ID[:FIELD=VALUE,...] (with --sweep; repeatable)")
    parser.add_argument("--no-controls", dest="controls", action="store_false",
                        help="label the grasps only, not the pushed-off and 10 cm controls")
    parser.add_argument("--json", type=Path, help="write every measurement here")
    args = parser.parse_args(argv)

    torch.set_num_threads(1)  # a trial worker owns one core
    sets = [dataclasses.replace(s, poses=s.poses[args.start:]) for s in load_dexgraspnet_sample(DEXGRASPNET_SAMPLE)]
    if args.sweep:
        results = sweep(args, sets)
        if args.json:
            args.json.write_text(json.dumps(results))
        return 0
    results, labels_of = {}, {}
    runs_of: dict[str, list[dict]] = {name: [] for name in args.backends}
    # Repeats interleave the backends (in turn reversed order), so a change of machine load spreads over
    # all of them and before/after pairs of one engine are measured side by side.
    for repeat in range(args.repeats):
        order = args.backends if repeat % 2 == 0 else args.backends[::-1]
        for name in order:
            backend = make_backend(name)
            assert backend.slots == 1, "the step count assumes one trial in flight"
            labels, n, total, clock = _label_all(backend, sets, args.every)
            backend.close()
            runs_of[name].append({
                "trials_per_s_core": n / total,
                "engine_steps_per_s": clock["steps"] / max(clock["engine_s"], 1e-9),
                "engine_share": clock["engine_s"] / total,
                "prepare_share": clock["prepare_s"] / total,
                "steps_per_trial": clock["steps"] / n,
                "cpu_s": total,
            })
            if name in labels_of:
                # Determinism across runs of one process: every repeat gives the same label bytes.
                for column in ("dir_held", "dir_displacement_m", "dir_rotation_deg", "success", "success_all6"):
                    if not np.array_equal(_cat(labels, column), _cat(labels_of[name], column), equal_nan=True):
                        raise SystemExit(f"{name}: {column} differs between repeats")
            labels_of[name] = labels
            print(f"{name} repeat {repeat}: {runs_of[name][-1]['trials_per_s_core']:.3f} trials/s/core",
                  file=sys.stderr, flush=True)
    for name in args.backends:
        runs = runs_of[name]
        result = {key: statistics.median(run[key] for run in runs) for key in runs[0]}
        result.update(candidates=n, runs=runs, rates=_rates(labels_of[name]))
        if name in args.full_check:
            protocol = make_backend(name).protocol
            full = make_backend(name, dataclasses.replace(protocol, early_stop=False))
            full_labels, _, full_total, _ = _label_all(full, sets, args.every)
            full.close()
            result["full_protocol"] = {"trials_per_s_core": n / full_total,
                                       "agreement": _agreement(labels_of[name], full_labels)}
        results[name] = result
        print(f"{name}: {json.dumps({k: v for k, v in result.items() if k != 'runs'})}", file=sys.stderr, flush=True)

    print("| backend | candidates | trials/s/core (runs) | engine steps/s | engine share | prepare share | "
          "physics steps/candidate | success | success_all6 | labels = full protocol |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in args.backends:
        r = results[name]
        full = r.get("full_protocol")
        agreement = (f"held {full['agreement']['dir_held']:.4f}, success {full['agreement']['success']:.4f}, "
                     f"all6 {full['agreement']['success_all6']:.4f} (full: {full['trials_per_s_core']:.2f}/s)"
                     if full else "n/a")
        each = ", ".join(f"{run['trials_per_s_core']:.2f}" for run in r["runs"])
        print(f"| {name} | {r['candidates']} | {r['trials_per_s_core']:.2f} ({each}) | {r['engine_steps_per_s']:.0f} | "
              f"{r['engine_share']:.0%} | {r['prepare_share']:.0%} | {r['steps_per_trial']:.0f} | "
              f"{r['rates']['success']:.1%} | {r['rates']['success_all6']:.1%} | {agreement} |")
    if len(args.backends) >= 2:
        # Rate ratios to the first backend, per repeat (measured side by side), then their median.
        first = args.backends[0]
        for name in args.backends[1:]:
            ratios = [b["trials_per_s_core"] / a["trials_per_s_core"] for a, b in zip(runs_of[first], runs_of[name])]
            results[name]["rate_ratio_to_first"] = {"median": statistics.median(ratios), "runs": ratios}
            print(f"- rate {name} / {first}: median {statistics.median(ratios):.3f} "
                  f"({', '.join(f'{x:.3f}' for x in ratios)})")
    if len(args.backends) >= 2:
        pairs = [(a, b) for i, a in enumerate(args.backends) for b in args.backends[i + 1:]]
        results["agreement"] = {f"{a} vs {b}": {"grasps": _agreement(labels_of[a], labels_of[b])} for a, b in pairs}
        if args.controls:
            from workers.trials.calibration import moved_back

            pushed_sets = [dataclasses.replace(s, poses=pushed_off(s.poses[::args.every], seed))
                           for seed, s in enumerate(sets)]
            back_sets = [dataclasses.replace(s, poses=moved_back(s.poses[::args.every], 0.10)) for s in sets]
            pushed, back = {}, {}
            for name in args.backends:
                backend = make_backend(name)
                pushed[name] = [backend.run(s.obj, s.poses) for s in pushed_sets]
                back[name] = [backend.run(s.obj, s.poses) for s in back_sets]
                backend.close()
            for a, b in pairs:
                results["agreement"][f"{a} vs {b}"]["pushed_off"] = _agreement(pushed[a], pushed[b])
            results["pushed_off_rates"] = {name: _rates(pushed[name]) for name in args.backends}
            results["moved_back_10cm_rates"] = {name: _rates(back[name]) for name in args.backends}
        for pair, parts in results["agreement"].items():
            print(f"\nagreement {pair} (fraction of equal labels):")
            for part, a in parts.items():
                print(f"- {part}: success {a['success']:.3f}, success_all6 {a['success_all6']:.3f}, "
                      f"dir_held {a['dir_held']:.3f}")
        for name, rates in results.get("pushed_off_rates", {}).items():
            print(f"- pushed off, {name}: success {rates['success']:.1%}, success_all6 {rates['success_all6']:.1%}")
        for name, rates in results.get("moved_back_10cm_rates", {}).items():
            print(f"- moved back 10 cm, {name}: success {rates['success']:.1%}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
