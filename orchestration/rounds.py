"""The round engine: a labelling request → draws → shards of labelled candidates, resumably.

A round is fixed by its inputs (``schemas.manifest.RoundInputs``: generator
identity, backend, protocol, seed, catalogue parameters). What it contains
grows with the requests made into it: each run computes the draws the
request needs beyond what the manifest says was drawn (``workers.plan``),
appends them as a new part with its own shards, writes the manifest (so the
plan survives a kill), then runs the round's chain of stages over every shard
not yet written, updating the manifest after each. Shards already written are
verified by sha256 and never rewritten; a request with other inputs is refused
unless ``force``, which replaces the round (shards, quarantine, report, MCAP).

One driver per round at a time: the engine holds the round's lease
(``workers.lease``) for the whole run; a second driver refuses with one line.
"""

from __future__ import annotations

import datetime as dt
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from schemas.layout import MANIFEST, REPORT, ROUND_DIR, ROUND_LEASE, SHARD, round_scope
from schemas.manifest import DrawRecord, RoundInputs, RoundManifest, RoundPart, ShardRecord
from ugg.conventions import SCALES, scale_key
from ugg.errors import BadInput
from workers.plan import ObjectScale, WorkItem, assign_shards, new_draws
from workers.stages import StageFailure
from workers.storage import Root


class RoundConflict(BadInput):
    """The round exists with other inputs."""


@dataclass(frozen=True)
class RoundRequest:
    """What ``ugg-pipeline label`` asks for: a round, and how many candidates of what it should hold."""

    root: str
    objects: str = "builtin:8"
    generator: str = "seed"
    shards: int = 8
    round: int = 0
    candidates_per_object: int = 4
    scales: tuple[float, ...] = (0.08, 0.10)
    backend: str = "sapien"
    protocol: str | None = None
    seed: int = 0
    force: bool = False
    #: Fraction of grasps whose trial is also written as MCAP (not an input: labels do not depend on it).
    record_mcap: float = 0.0
    #: A discriminator checkpoint (folder, URI or ``default``) that scores every candidate before simulation.
    disc: str | None = None
    #: With ``disc``: simulate only the top ``keep`` of each (object, scale)'s candidates drawn by this run.
    keep: int | None = None
    #: The sources to label, when the caller picked them (``refresh``); ``None`` resolves ``objects``.
    sources: tuple | None = None
    #: ``(source uri, object id)`` computed from the files' content (``refresh``), so that a file
    #: changed under the same name is catalogued again (``orchestration.catalogue.add_objects``).
    content_ids: tuple[tuple[str, str], ...] = ()
    #: The registered hand (``ugg.hand.registry``) of every candidate and label: a round holds one hand.
    hand: str = "shadow"


@dataclass
class RoundSummary:
    round: int
    objects: int = 0
    candidates: int = 0
    parts: int = 0
    shards_total: int = 0
    shards_skipped: int = 0
    shards_written: int = 0
    new_candidates: int = 0
    trials_simulated: int = 0
    retries: int = 0
    errors: int = 0
    rows: int = 0
    successes: int = 0
    success_rate: float = 0.0
    success_all6_rate: float = 0.0
    mean_penetration_mm: float = 0.0
    simulate_wall_s: float = 0.0
    trials_per_s: float | None = None
    status: str = "running"
    quarantined: list[str] = field(default_factory=list)

    @property
    def nothing_to_do(self) -> bool:
        return self.shards_written == 0 and self.status == "complete"

    def table(self) -> list[tuple[str, str]]:
        rate = "n/a (nothing simulated)" if self.trials_per_s is None else f"{self.trials_per_s:.2f}"
        return [
            ("objects", str(self.objects)),
            ("candidates (new this run)", f"{self.candidates} ({self.new_candidates})"),
            ("rows", str(self.rows)),
            ("success rate", f"{100 * self.success_rate:.1f} %"),
            ("success_all6 rate", f"{100 * self.success_all6_rate:.1f} %"),
            ("mean max penetration", f"{self.mean_penetration_mm:.2f} mm"),
            # Sampling and simulation overlap, so this is the round's rate, not the simulator's.
            ("labelled/s (sample+simulate)", rate),
            ("shards written / skipped", f"{self.shards_written} / {self.shards_skipped}"),
            ("retries", str(self.retries)),
            ("errors", str(self.errors)),
        ]


def _now() -> str:
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")


def read_manifest(root: Root, round_index: int) -> RoundManifest | None:
    path = MANIFEST.format(round=round_index)
    if not root.exists(path):
        return None
    return RoundManifest.from_json(root.read_bytes(path).decode(), source=root.path(path))


def write_manifest(root: Root, manifest: RoundManifest) -> None:
    manifest.updated_at = _now()
    manifest.check()
    root.write_bytes_atomic(MANIFEST.format(round=manifest.round), manifest.to_json().encode())


def remove_round(root: Root, round_index: int) -> None:
    """Delete a round's shards, manifest, quarantine, report and recordings (``--force``)."""
    from schemas.layout import ERRORS_DIR, MCAP_DIR, ROUND_LEASE

    lease = ROUND_LEASE.format(round=round_index).rsplit("/", 1)[1]
    for folder in (ROUND_DIR.format(round=round_index), ERRORS_DIR.format(scope=round_scope(round_index)),
                   MCAP_DIR.format(round=round_index)):
        for path in root.list(folder):
            if not path.endswith("/" + lease):
                root.delete(path)
    root.delete(REPORT.format(round=round_index))


def round_lease(root: Root, round_index: int):
    """The lease a driver of ``round_index`` holds (``workers.lease.Lease``)."""
    from workers.lease import Lease

    return Lease(root, ROUND_LEASE.format(round=round_index), what=f"round {round_index}")


def run_round(
    request: RoundRequest,
    *,
    runner,
    on_event: Callable[[str, dict], None] = lambda kind, info: None,
) -> RoundSummary:
    """Label ``request`` into its round and return the summary (also written to ``reports/``)."""
    from orchestration.catalogue import add_objects
    from orchestration.package_versions import package_versions
    from ugg.generators import make_generator
    from ugg.objects.sources import resolve_objects
    from workers.dataset import Dataset

    root = Root.open(request.root)
    inputs, identity, backend, protocol_json, scorer = round_inputs(
        request.generator, request.backend, request.protocol, request.seed, request.disc, request.keep, hand=request.hand)
    sources = list(request.sources) if request.sources is not None else resolve_objects(request.objects)
    # A replay decides scales and counts per object from its records; a sampler takes the requested ones.
    replayed = make_generator(request.generator, request.hand) if identity.decides_counts else None
    recorded = {src.uri: replayed.recorded_counts(src.name) for src in sources} if replayed else {}
    replay = any(counts is not None for counts in recorded.values())
    scales_needed = {s for counts in recorded.values() for s in (counts or {})} if replay else set(request.scales)
    catalogue_params = inputs.catalogue_params

    with round_lease(root, request.round):
        report = add_objects(
            root.uri, sources, runner=runner, scales=tuple(sorted(scales_needed)) or SCALES,
            on_progress=lambda done, total: on_event("prepare", {"done": done, "total": total}),
            content_ids=dict(request.content_ids),
        )
        dataset = Dataset(root)
        digest = inputs.digest()
        manifest = read_manifest(root, request.round)
        if manifest is not None and manifest.inputs_digest != digest:
            changed = ", ".join(inputs.differences(manifest.inputs))
            if not request.force:
                raise RoundConflict(
                    f"round {request.round} in {root.public_uri} was made from other inputs (differs in: {changed}); "
                    f"use another --round, or --force to replace it"
                )
            manifest = None
        if manifest is None or request.force:
            remove_round(root, request.round)
            manifest = RoundManifest(round=request.round, inputs=inputs, inputs_digest=digest, created_at=_now())
        manifest.package_versions = package_versions()
        manifest.status = "running"

        # The request: candidates per (object, scale) of the wanted objects at the catalogue's parameters.
        wanted_ids = {report.object_ids[src.uri]: src.uri for src in sources if src.uri in report.object_ids}
        requested, seen = [], set()
        for row in _catalogue_rows(dataset, sorted(wanted_ids), catalogue_params):
            key = (row["object_id"], scale_key(row["scale"]))
            if replay:
                count = (recorded.get(wanted_ids[row["object_id"]]) or {}).get(key[1], 0)
            else:
                count = request.candidates_per_object if key[1] in {scale_key(s) for s in request.scales} else 0
            if count and key not in seen:
                seen.add(key)
                requested.append(ObjectScale(row["object_id"], row["name"], key[1], count))
        if not requested and not manifest.parts:
            raise BadInput(f"no candidates to label: '{request.objects}' gave no usable object at the requested scales")

        draws = new_draws(requested, manifest.drawn(), identity.block_size, request.seed)
        if draws:
            cut = assign_shards(draws, request.shards, keep_pairs_together=scorer is not None and scorer.keep is not None)
            part = RoundPart(
                part=len(manifest.parts), shards=len(cut),
                request={"objects": request.objects, "candidates_per_object": request.candidates_per_object,
                         "scales": sorted(scale_key(s) for s in request.scales), "shards": request.shards},
                draws=[DrawRecord(s, i.object_id, i.object_name, i.scale, i.first, i.count, i.seed)
                       for s, items in enumerate(cut) for i in items],
            )
            manifest.parts.append(part)
        write_manifest(root, manifest)

        summary = RoundSummary(round=request.round, parts=len(manifest.parts),
                               shards_total=sum(p.shards for p in manifest.parts),
                               new_candidates=sum(i.count for i in draws))
        summary.errors = len(report.errors)
        summary.quarantined = [f"{e.input}: {e.reason}" for e in report.errors]
        jobs = _pending_jobs(root, dataset, manifest, identity, backend, protocol_json, digest, request, summary)
        write_manifest(root, manifest)
        on_event("plan", {"todo": len(jobs), "skipped": summary.shards_skipped, "total": summary.shards_total})

        started = time.perf_counter()
        if jobs:
            _run_jobs(root, manifest, jobs, identity, backend, protocol_json, runner, summary, on_event, scorer)
        summary.simulate_wall_s = time.perf_counter() - started

        manifest.status = "complete" if all(p.complete for p in manifest.parts) else "running"
        write_manifest(root, manifest)
        _fill_statistics(dataset, manifest, summary)
        summary.status = manifest.status
        if summary.trials_simulated:
            summary.trials_per_s = summary.trials_simulated / max(summary.simulate_wall_s, 1e-9)
        root.write_bytes_atomic(REPORT.format(round=request.round),
                                (json.dumps(summary.__dict__, indent=2) + "\n").encode())
    return summary


def round_inputs(generator: str, backend: str, protocol: str | None, seed: int, disc: str | None = None,
                 keep: int | None = None, *, hand: str = "shadow"):
    """``(RoundInputs, generator identity, backend id, protocol JSON, scorer or None)`` of a request: what fixes a
    round, for the registered hand ``hand`` (a round holds one hand)."""
    from ugg.generators import describe_generator
    from ugg.hand.registry import get_hand
    from ugg.objects.mesh import PrepareParams
    from workers.decompose import CoacdParams
    from workers.trials import protocol_json_for, resolve_backend

    protocol_json = protocol_json_for(backend, protocol)
    backend_id = resolve_backend(backend, protocol)
    identity = describe_generator(generator, hand)
    if keep is not None and disc is None:
        raise BadInput("--keep needs --disc: candidates are ranked by a discriminator")
    scorer = None
    if disc is not None:
        from workers.scorers import describe_scorer

        scorer = describe_scorer(disc, keep, hand=hand)
    protocol_params = json.loads(protocol_json)
    catalogue_params = {"prepare": json.loads(PrepareParams().to_json()), "decompose": json.loads(CoacdParams().key_json())}
    inputs = RoundInputs(
        generator=identity.id, generator_params=json.loads(identity.params_json),
        checkpoint_sha256=identity.checkpoint_sha256, block_size=identity.block_size, backend=backend_id,
        protocol=protocol_params["id"], protocol_params=protocol_params, seed=seed, catalogue_params=catalogue_params,
        scorer=None if scorer is None else scorer.as_inputs(), hand=get_hand(hand).identity,
    )
    return inputs, identity, backend_id, protocol_json, scorer


def _catalogue_rows(dataset, object_ids: list[str], catalogue_params: dict) -> list[dict]:
    """Plain catalogue rows (no points) of ``object_ids`` under the round's catalogue parameters."""
    import pyarrow.compute as pc

    if not object_ids:
        return []
    from workers.dataset import catalogue_filter

    wanted = pc.field("object_id").isin(object_ids) & catalogue_filter(catalogue_params)
    return dataset.catalogue(["object_id", "name", "scale"], wanted).to_pylist()


def _object_refs(dataset, keys: set[tuple[str, float]], catalogue_params: dict):
    import pyarrow.compute as pc

    from workers.catalogue import object_refs
    from workers.dataset import catalogue_filter

    ids = sorted({k[0] for k in keys})
    wanted = pc.field("object_id").isin(ids) & catalogue_filter(catalogue_params)
    refs = {ref.key: ref for ref in object_refs(dataset.catalogue(None, wanted)) if ref.key in keys}
    missing = keys - set(refs)
    if missing:
        raise BadInput(f"the catalogue has no row for {sorted(missing)[:3]} under the round's catalogue parameters")
    return refs


def _pending_jobs(root, dataset, manifest, identity, backend, protocol_json, digest, request, summary):
    """The shards of every part that are not written yet (a written shard is checked by sha256)."""
    from workers.labelling import ShardJob, read_shard_identity, shard_stats

    pending = []
    # A compacted shard stands for the shards it covers (which `dataset compact --prune` may have
    # deleted); one whose file is gone is dropped, and its shards are checked as if never compacted.
    manifest.compacted = [c for c in manifest.compacted if root.exists(c.path)]
    covered = manifest.covered()
    for part in manifest.parts:
        by_shard: dict[int, list[WorkItem]] = {}
        for d in part.draws:
            by_shard.setdefault(d.shard, []).append(WorkItem(d.object_id, d.object_name, d.scale, d.first, d.count, d.seed))
        for shard in range(part.shards):
            job_path = SHARD.format(round=manifest.round, part=part.part, shard=shard, shards=part.shards)
            record = part.written.get(shard)
            if (part.part, shard) in covered:
                summary.shards_skipped += 1
                continue
            if root.exists(job_path):
                recorded_digest, sha = read_shard_identity(root, job_path)
                if record is not None and record.sha256 == sha:
                    summary.shards_skipped += 1
                    continue
                if record is None and recorded_digest == digest:  # written, but the manifest update was lost
                    n_rows, n_success, sim_s = shard_stats(root, job_path)
                    part.written[shard] = ShardRecord(job_path, n_rows, sha, n_success, sim_s, 1)
                    summary.shards_skipped += 1
                    continue
            part.written.pop(shard, None)
            pending.append((part.part, shard, part.shards, tuple(by_shard.get(shard, ()))))
    keys = {i.key for *_, items in pending for i in items}
    refs = _object_refs(dataset, keys, manifest.inputs.catalogue_params) if keys else {}
    return [
        ShardJob(root_uri=root.uri, round=manifest.round, part=p, shard=s, shards=n, items=items,
                 objects={i.key: refs[i.key] for i in items}, generator=identity, backend=backend,
                 protocol_json=protocol_json, inputs_digest=digest, record_mcap=request.record_mcap)
        for p, s, n, items in pending
    ]


def _run_jobs(root, manifest, jobs, identity, backend, protocol_json, runner, summary, on_event, scorer=None) -> None:
    from workers.labelling import ShardWork, round_chain, write_shard

    sample_gpus = _sample_gpus(runner, identity)
    chain = round_chain(identity, backend, protocol_json, sample_gpus=sample_gpus, scorer=scorer)

    def record(outcome, attempts: int) -> None:
        part = manifest.parts[outcome.part]
        part.written[outcome.shard] = ShardRecord(outcome.path, outcome.rows, outcome.sha256, outcome.successes,
                                                  outcome.sim_time_s, attempts, len(outcome.errors))
        write_manifest(root, manifest)
        summary.shards_written += 1
        summary.trials_simulated += outcome.trials
        on_event("written", {"part": outcome.part, "shard": outcome.shard, "rows": outcome.rows})

    def retried(index: int, attempt: int, reason: str) -> None:
        summary.retries += 1
        on_event("retry", {"shard": jobs[index].shard, "attempt": attempt, "reason": reason})

    for index, outcome, attempts in runner.run(chain, [ShardWork(job) for job in jobs], on_retry=retried):
        job = jobs[index]
        if isinstance(outcome, StageFailure) and outcome.worker_died:
            summary.retries += 1
            on_event("retry", {"shard": job.shard, "attempt": attempts + 1, "reason": f"{outcome.reason}; labelling its items one by one"})
            outcome = write_shard(_isolate(job, chain, runner))
            record(outcome, attempts + 1)
        elif isinstance(outcome, StageFailure):
            summary.errors += 1
            summary.quarantined.append(f"part {job.part} shard {job.shard}: {outcome.stage}: {outcome.reason} (rerun to retry)")
        else:
            record(outcome, attempts)


def _isolate(job, chain, runner):
    """Label a shard's items one at a time; an item whose worker dies on each attempt is quarantined."""
    from workers.errors import ErrorRecord
    from workers.labelling import ShardWork

    works = [ShardWork(job.single(item)) for item in job.items]
    tables, errors, trials = [], [], 0
    for index, outcome, _ in runner.run(chain.without_last(), works):
        item = job.items[index]
        if isinstance(outcome, StageFailure):
            errors.append(ErrorRecord("simulate", f"{item.object_name}@{item.scale:g}",
                                      f"quarantined: {outcome.reason}", item.object_id))
        else:
            tables.extend(outcome.tables)
            errors.extend(outcome.errors)
            trials += outcome.trials
    return ShardWork(job, tables=tuple(tables), errors=tuple(errors), trials=trials)


def _sample_gpus(runner, identity) -> float:
    """A sampling worker's GPUs: what the generator asks for, where the cluster has GPUs at all."""
    if identity.gpus <= 0:
        return 0.0
    return identity.gpus if runner.gpus() >= identity.gpus else 0.0


def _fill_statistics(dataset, manifest: RoundManifest, summary: RoundSummary) -> None:
    summary.candidates = sum(manifest.drawn().values())
    summary.objects = len({k[0] for k in manifest.drawn()})
    round_errors = dataset.errors(round_scope(manifest.round))
    summary.errors += round_errors.num_rows
    summary.quarantined += [
        f"{i}: {r}" for i, r in zip(round_errors.column("input").to_pylist(), round_errors.column("reason").to_pylist())
    ]
    table = dataset.grasps([manifest.round], ["success", "success_all6", "max_penetration_m"])
    if not table.num_rows:
        return
    summary.rows = table.num_rows
    summary.successes = int(np.asarray(table.column("success")).sum())
    summary.success_rate = summary.successes / table.num_rows
    summary.success_all6_rate = float(np.asarray(table.column("success_all6")).mean())
    summary.mean_penetration_mm = 1000.0 * float(np.asarray(table.column("max_penetration_m")).mean())
