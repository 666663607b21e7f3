"""``ugg-pipeline refresh``: the nightly dataset job, built on the round engine.

One refresh per root at a time (the root's lease, ``REFRESH_LEASE``). A refresh

1. resolves SOURCE and recognises each file by the sha256 of its bytes: a
   file the newest version remembers with the same bytes keeps its object
   id; any other is read as a mesh to compute its object id (content, not
   name: a file changed under the same name is a new object); a file that
   was quarantined with the same bytes is not retried until it changes;
2. picks the round (see :func:`choose_round`) and counts, for every
   (object, scale), the candidates already drawn under the current
   generator, backend and protocol; without ``relabel`` candidates drawn
   under another protocol or another version of the same backend (older
   ones) count too, so such a change relabels nothing unless asked;
3. when nothing is missing and the newest version still describes the root,
   stops: no file is written (only its lease is created and removed) and
   Ray is never started;
4. otherwise runs the round engine on just the sources that need work
   (``run_round``: catalogue first, so only new or changed meshes are
   prepared and decomposed, then only the missing draws), and writes the
   next dataset version.

Round choice: ``--round K`` when given; else the highest round whose
inputs (generator identity, backend, protocol, seed, catalogue parameters)
equal the current ones (with ``relabel``: that also recorded the current
backend package version); else one past the highest round (0 on an empty
root). So a nightly refresh keeps adding parts to one round until an input
changes, and a changed input starts a new round instead of being refused.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from schemas.dataset_version import SourceRecord
from schemas.layout import REFRESH_DISC_MARKER, REFRESH_LEASE
from ugg.conventions import scale_key
from ugg.errors import BadInput
from ugg.files import file_sha256
from workers.storage import Root, public_uri

#: Exit codes for schedulers (README "Nightly refresh").
EXIT_DONE = 0
#: Nothing new is success for a scheduler (a Kubernetes Job or cron must not report it as a failure);
#: the one line on stderr says so, and ``RefreshOutcome.nothing_to_do`` tells callers apart.
EXIT_NOTHING_TO_DO = 0
EXIT_BAD_INPUT = 2
EXIT_PARTIAL = 3
EXIT_LOCKED = 75


@dataclass(frozen=True)
class RefreshRequest:
    root: str
    objects: str
    generator: str = "seed"
    candidates_per_object: int = 4
    scales: tuple[float, ...] = (0.08, 0.10)
    backend: str = "sapien"
    protocol: str | None = None
    seed: int = 0
    round: int | None = None
    shards: int = 8
    relabel: bool = False
    #: The registered hand whose grasps it samples and labels (its rounds hold that hand).
    hand: str = "shadow"
    #: A discriminator (folder, URI or ``default``) scoring every candidate, and the top n kept per (object, scale).
    disc: str | None = None
    keep: int | None = None
    #: Retrain the discriminator (``train-disc`` on every round) once this many rows arrived since its last training.
    retrain_disc_after: int | None = None


@dataclass
class RefreshOutcome:
    round: int | None = None
    sources: int = 0
    new_objects: list[str] = field(default_factory=list)
    changed_objects: list[str] = field(default_factory=list)
    #: Sources refused this run (``uri: reason``).
    quarantined: list[str] = field(default_factory=list)
    #: Sources refused by an earlier run whose bytes did not change (not retried).
    still_quarantined: int = 0
    pairs_to_label: int = 0
    new_candidates: int = 0
    shards_written: int = 0
    version: int | None = None
    nothing_to_do: bool = False
    summary: object = None
    #: The discriminator checkpoint this run trained (``retrain_disc_after``), or ``None``.
    retrained_disc: str | None = None

    @property
    def exit_code(self) -> int:
        return EXIT_PARTIAL if self.quarantined else EXIT_DONE

    def line(self) -> str:
        if self.nothing_to_do:
            held = f", {self.still_quarantined} quarantined source(s) unchanged" if self.still_quarantined else ""
            at = f" (version v{self.version:04d})" if self.version else ""
            return f"nothing new: {self.sources} source(s) already catalogued and labelled{held}{at}"
        version = f"version v{self.version:04d}" if self.version else "no new version"
        partial = f"; {len(self.quarantined)} quarantined (partial)" if self.quarantined else ""
        return (f"refreshed round {self.round}: {len(self.new_objects)} new and {len(self.changed_objects)} changed "
                f"object(s), {self.new_candidates} candidates in {self.shards_written} shard(s); {version}{partial}")


def choose_round(dataset, digest: str, explicit: int | None, backend_package: str, relabel: bool) -> int:
    """The round a refresh labels into (module docstring); ``backend_package`` is the engine's package name."""
    if explicit is not None:
        return explicit
    rounds = dataset.rounds()
    if relabel:
        from orchestration.package_versions import package_versions

        backend_version = package_versions().get(backend_package)
    for k in reversed(rounds):
        manifest = dataset.manifest(k)
        if manifest.inputs_digest != digest:
            continue
        if relabel and manifest.package_versions.get(backend_package) != backend_version:
            continue
        return k
    return (rounds[-1] + 1) if rounds else 0


def _family(versioned_id: str) -> str:
    """``sapien-gravity-v1`` → ``sapien-gravity``: the backend without its version."""
    return versioned_id.rsplit("-v", 1)[0]


def _same_but_versions(a, b) -> bool:
    """Whether two rounds' inputs differ at most in the protocol or the backend's version (not its engine),
    or in the scorer: a candidate labelled without a discriminator's ranking is still labelled."""
    allowed = {"protocol", "protocol_params", "backend", "scorer"}
    return set(a.differences(b)) <= allowed and _family(a.backend) == _family(b.backend)


def refresh(
    request: RefreshRequest,
    *,
    make_runner: Callable[[], object],
    on_event: Callable[[str, dict], None] = lambda kind, info: None,
    on_locked: Callable[[], None] | None = None,
) -> RefreshOutcome:
    """Bring ``request.root`` up to date with ``request.objects`` (module docstring).

    ``make_runner`` is called only when there is work, so a refresh with
    nothing new never starts Ray. Raises ``LeaseHeld`` when another refresh
    holds the root, ``ValueError`` for bad input.
    """
    from orchestration.rounds import RoundRequest, round_inputs, run_round
    from orchestration.versions import describes, write_version
    from ugg.objects.mesh import PrepareParams, prepare_mesh
    from ugg.objects.sources import resolve_objects
    from workers.dataset import Dataset
    from workers.lease import Lease

    # Bad input fails before the lease is taken.
    sources = resolve_objects(request.objects)
    inputs, identity, backend, _, _ = round_inputs(request.generator, request.backend, request.protocol, request.seed,
                                                   request.disc, request.keep, hand=request.hand)
    if identity.decides_counts:
        raise BadInput(f"--generator {request.generator}: refresh labels sampled candidates; replay with 'label'")
    root = Root.open(request.root)
    outcome = RefreshOutcome(sources=len(sources))

    with Lease(root, REFRESH_LEASE, what="refresh"):
        dataset = Dataset(root)
        latest = dataset.latest_version()
        remembered = latest.sources if latest is not None else {}
        # A file moved or copied under another name is still recognised by its bytes.
        by_sha = {r.sha256: r for r in remembered.values()}

        # 1. Content ids; unchanged quarantined files are left alone.
        content_ids: dict[str, str] = {}
        learnt: dict[str, SourceRecord] = {}
        untried = []
        for source in sources:
            sha = file_sha256(source.path)
            known = remembered.get(source.uri)
            if known is None or known.sha256 != sha:
                known = by_sha.get(sha, known)
            if known is not None and known.sha256 == sha:
                if known.object_id is None:
                    outcome.still_quarantined += 1
                else:
                    content_ids[source.uri] = known.object_id
                continue
            try:
                content_ids[source.uri] = prepare_mesh(source, PrepareParams()).object_id
            except Exception:
                untried.append(source)  # the catalogue stage quarantines it with the reason
            learnt[source.uri] = SourceRecord(sha256=sha, object_id=content_ids.get(source.uri))
            if source.uri in content_ids and known is not None and known.object_id not in (None, content_ids[source.uri]):
                outcome.changed_objects.append(source.uri)

        # 2. What is missing, per (object, scale).
        digest = inputs.digest()
        # package_versions() names the engine's package ("sapien"), not the backend id ("sapien-gravity-v1").
        package = backend.split("-", 1)[0]
        outcome.round = choose_round(dataset, digest, request.round, package, request.relabel)
        drawn: dict[tuple[str, float], int] = {}
        for k in dataset.rounds():
            manifest = dataset.manifest(k)
            counts = (k == outcome.round and manifest.inputs_digest == digest) or (
                not request.relabel and _same_but_versions(manifest.inputs, inputs))
            if counts:
                for key, n in manifest.drawn().items():
                    drawn[key] = max(drawn.get(key, 0), n)
        current = dataset.manifest(outcome.round) if outcome.round in dataset.rounds() else None
        unfinished = current is not None and (current.status != "complete" or not all(p.complete for p in current.parts))
        catalogued = _catalogued(dataset, inputs.catalogue_params)
        catalogued_ids = {object_id for object_id, _ in catalogued}
        by_id = {}
        for source in sources:
            object_id = content_ids.get(source.uri)
            if object_id is None:
                continue
            short = [s for s in request.scales if drawn.get((object_id, scale_key(s)), 0) < request.candidates_per_object
                     or (object_id, scale_key(s)) not in catalogued]
            if short:
                by_id.setdefault(object_id, source)
                outcome.pairs_to_label += len(short)
            if object_id not in catalogued_ids and source.uri not in outcome.changed_objects:
                outcome.new_objects.append(source.uri)
        todo = [*by_id.values(), *untried]
        in_round = {object_id for object_id, _ in current.drawn()} if current is not None else set()

        if not todo and not unfinished:
            if describes(latest, dataset) and not learnt:
                outcome.nothing_to_do = True
                outcome.version = latest.version if latest is not None else None
                return outcome

        # 3. The work: the round engine on just these sources, then a version.
        changed: dict = {"round": outcome.round, "new_objects": sorted(outcome.new_objects),
                         "changed_objects": sorted(outcome.changed_objects)}
        if todo or unfinished:
            # The round summary lists every quarantined item of the round; this run is partial only for new ones.
            from schemas.layout import round_scope

            earlier = dataset.errors(round_scope(outcome.round))
            earlier_lines = {f"{i}: {r}" for i, r in zip(earlier.column("input").to_pylist(),
                                                         earlier.column("reason").to_pylist())}
            runner = make_runner()
            summary = run_round(
                RoundRequest(
                    root=root.uri, objects=request.objects, generator=request.generator, shards=request.shards,
                    round=outcome.round, candidates_per_object=request.candidates_per_object,
                    scales=tuple(request.scales), backend=request.backend, protocol=request.protocol,
                    seed=request.seed, disc=request.disc, keep=request.keep, hand=request.hand,
                    sources=tuple(todo) if todo else tuple(s for s in sources if content_ids.get(s.uri) in in_round),
                    content_ids=tuple(sorted(content_ids.items())),
                ),
                runner=runner, on_event=on_event,
            ) if by_id or unfinished else None
            if summary is None:  # only sources that fail to load: quarantine them through the catalogue stage
                from orchestration.catalogue import add_objects

                report = add_objects(root.uri, untried, runner=runner, scales=tuple(request.scales))
                outcome.quarantined = [f"{e.input}: {e.reason}" for e in report.errors]
            else:
                outcome.summary = summary
                outcome.new_candidates = summary.new_candidates
                outcome.shards_written = summary.shards_written
                outcome.quarantined = [line for line in summary.quarantined if line not in earlier_lines]
                if summary.status != "complete":
                    outcome.quarantined.append(f"round {summary.round} is not complete (rerun to retry)")
            changed |= {"new_candidates": outcome.new_candidates, "shards_written": outcome.shards_written,
                        "quarantined": sorted(outcome.quarantined)}
        else:
            changed |= {"note": "the root changed outside refresh (label, objects add or compact)"}
        for source in untried:
            # Remembered as refused only when the catalogue stage refused it too; otherwise the next run retries.
            reason = next((q.split(": ", 1)[1] for q in outcome.quarantined if q.startswith(f"{source.uri}: ")), None)
            if reason is None:
                learnt.pop(source.uri)
            else:
                learnt[source.uri] = SourceRecord(sha256=learnt[source.uri].sha256, reason=reason)
        dataset = Dataset(root)
        if request.retrain_disc_after is not None:
            outcome.retrained_disc = _retrain_disc_if_due(dataset, request.retrain_disc_after, request.hand)
            if outcome.retrained_disc:
                changed |= {"retrained_disc": outcome.retrained_disc}
        version = write_version(dataset, changed=changed, generator=identity.id, backend=backend,
                                protocol=inputs.protocol, sources=learnt)
        outcome.version = version.version if version is not None else (latest.version if latest else None)
    return outcome


def _retrain_disc_if_due(dataset, after_rows: int, hand: str) -> str | None:
    """Train a discriminator on every round when ``after_rows`` rows arrived since the last one refresh trained.

    The last training's row count is in ``checkpoints/disc/refresh/trained_rows.json``; each training
    goes to a folder named by its data (``train-disc``'s default), so none overwrites another.
    """
    import json

    from orchestration.train_disc import DiscTrainRequest, train_disc

    rows = sum(dataset.manifest(k).rows for k in dataset.rounds())
    marker = REFRESH_DISC_MARKER
    trained = json.loads(dataset.root.read_bytes(marker))["rows"] if dataset.root.exists(marker) else 0
    if rows - trained < after_rows:
        return None
    result = train_disc(DiscTrainRequest(root=dataset.root.uri, hand=hand), log=lambda message: None)
    dataset.root.write_bytes_atomic(marker, (json.dumps({"rows": rows, "checkpoint": public_uri(result["out"])}) + "\n").encode())
    return result["out"]


def _catalogued(dataset, catalogue_params: dict) -> set[tuple[str, float]]:
    """``(object_id, scale_key)`` catalogued under the round's catalogue parameters."""
    from workers.dataset import catalogue_filter

    table = dataset.catalogue(["object_id", "scale"], catalogue_filter(catalogue_params))
    return {(oid, scale_key(sc)) for oid, sc in zip(table.column("object_id").to_pylist(), table.column("scale").to_pylist())}

