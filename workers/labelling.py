"""The stages of a labelling round: sample → simulate → write, over one shard at a time.

A round is the chain :func:`round_chain` declares; each stage is a plain
class with the stage contract of :mod:`workers.stages` and keeps its heavy
state (a generator built from its identity, a trial engine) on its own
instance, built once per worker by ``setup()``. Work flows through the chain
as a :class:`ShardWork`; the write stage ends it with a :class:`ShardOutcome`.
A scoring stage (a discriminator ranking candidates) slots in between sample
and simulate by adding it to the chain.

Write order (DESIGN §5): the shard's quarantine first, then the shard, both
under deterministic names, so a shard that exists always has its quarantine
beside it, whatever was killed when.
"""

from __future__ import annotations

from ugg.errors import BadInput

import hashlib
from dataclasses import dataclass, field, replace

import numpy as np
import pyarrow as pa

from schemas import GRASPS, grasps_schema, validate
from schemas.layout import SHARD, SHARD_ERRORS
from ugg.conventions import N_CONTACTS
from ugg.generators.base import GeneratorIdentity
from workers.catalogue import InstanceCache, ObjectRef
from workers.errors import ErrorRecord, write_shard_errors
from workers.plan import WorkItem, grasp_id
from workers.scorers import ScorerIdentity
from workers.stages import Resources
from workers.storage import Root

INPUTS_DIGEST_KEY = b"ugg.inputs_digest"
SHARD_KEY = b"ugg.shard"


@dataclass(frozen=True)
class ShardJob:
    """One shard of one part of a round: the unit of work and of retry."""

    root_uri: str
    round: int
    part: int
    shard: int
    shards: int
    items: tuple[WorkItem, ...]
    objects: dict[tuple[str, float], ObjectRef]
    generator: GeneratorIdentity
    backend: str
    protocol_json: str
    inputs_digest: str
    record_mcap: float = 0.0

    @property
    def path(self) -> str:
        return SHARD.format(round=self.round, part=self.part, shard=self.shard, shards=self.shards)

    @property
    def errors_path(self) -> str:
        return SHARD_ERRORS.format(round=self.round, part=self.part, shard=self.shard, shards=self.shards)

    def object_for(self, item: WorkItem) -> ObjectRef:
        return self.objects[item.key]

    def single(self, item: WorkItem) -> ShardJob:
        """This job reduced to one of its items (to isolate an item that kills its worker)."""
        return replace(self, items=(item,), objects={item.key: self.object_for(item)})


@dataclass(frozen=True)
class ItemCandidates:
    """The generator's output for one work item (or the reason it failed)."""

    item: WorkItem
    hand_poses: np.ndarray | None
    contact_anchors: np.ndarray | None
    error: str | None = None
    disc_scores: np.ndarray | None = None
    #: Candidate indices of the rows, when a scoring stage kept only some of the draw (default: the whole draw).
    indices: np.ndarray | None = None


@dataclass(frozen=True)
class ShardWork:
    """A shard on its way through the chain: what each stage has added so far."""

    job: ShardJob
    sampled: tuple[ItemCandidates, ...] = ()
    tables: tuple[pa.Table, ...] = ()
    errors: tuple[ErrorRecord, ...] = ()
    trials: int = 0


@dataclass(frozen=True)
class ShardOutcome:
    """A written shard: its manifest facts and the items it had to quarantine."""

    part: int
    shard: int
    path: str
    rows: int
    successes: int
    sha256: str
    sim_time_s: float
    trials: int
    errors: tuple[ErrorRecord, ...] = ()


@dataclass
class SampleStage:
    """Draw the candidates of every item of a shard from the round's generator (built once per worker)."""

    generator: GeneratorIdentity
    gpus: float = 0.0
    name: str = "sample"
    resources: Resources = field(init=False)
    _built: object = field(default=None, init=False, repr=False)
    _objects: InstanceCache = field(default_factory=InstanceCache, init=False, repr=False)

    def __post_init__(self) -> None:
        self.resources = Resources(cpus=self.generator.cpus, gpus=self.gpus)

    def setup(self) -> None:
        if self._built is None:
            from ugg.generators import build_generator

            self._built = build_generator(self.generator)

    def process(self, work: ShardWork) -> ShardWork:
        self.setup()
        job = work.job
        if job.generator != self.generator:
            raise BadInput(f"shard {job.shard} wants generator {job.generator.key}, this worker holds {self.generator.key}")
        out = []
        for item in job.items:
            try:
                obj = self._objects.get(job.root_uri, job.object_for(item))
                candidates = self._built.sample_range(obj, item.first, item.count, item.seed)
                if len(candidates) != item.count:
                    raise BadInput(f"{item.count} candidates asked, {len(candidates)} drawn")
                out.append(ItemCandidates(item, candidates.hand_poses, candidates.contact_anchors))
            except Exception as exc:  # one bad object must not sink the shard
                out.append(ItemCandidates(item, None, None, error=f"{type(exc).__name__}: {exc}"))
        return replace(work, sampled=tuple(out))


@dataclass
class ScoreStage:
    """Score every candidate with the discriminator (``disc_score``) and keep the top n per (object, scale)."""

    scorer: ScorerIdentity
    name: str = "score"
    resources: Resources = field(default_factory=lambda: Resources(cpus=1.0))
    _model: object = field(default=None, init=False, repr=False)

    def setup(self) -> None:
        if self._model is None:
            from workers.scorers import load_scorer

            self._model = load_scorer(self.scorer)

    def process(self, work: ShardWork) -> ShardWork:
        from ugg.disc.scoring import score, top_n_per_group

        self.setup()
        job = work.job
        scored = []
        for entry in work.sampled:
            if entry.error is not None:
                scored.append(entry)
                continue
            ref = job.object_for(entry.item)
            probabilities = score(self._model, ref.points, entry.hand_poses, entry.contact_anchors, normals=ref.normals)
            scored.append(replace(entry, disc_scores=probabilities))
        if self.scorer.keep is None:
            return replace(work, sampled=tuple(scored))
        # Rank each (object, scale) over all its candidates in the shard (the planner keeps them together).
        rows = [(i, k) for i, e in enumerate(scored) if e.error is None for k in range(len(e.hand_poses))]
        if not rows:
            return replace(work, sampled=tuple(scored))
        scores = np.concatenate([scored[i].disc_scores[k : k + 1] for i, k in rows])
        keys = [scored[i].item.key for i, _ in rows]
        kept = {rows[j] for j in top_n_per_group(scores, keys, self.scorer.keep)}
        out = []
        for i, entry in enumerate(scored):
            if entry.error is not None:
                out.append(entry)
                continue
            mask = np.array([(i, k) in kept for k in range(len(entry.hand_poses))], dtype=bool)
            out.append(replace(
                entry, hand_poses=entry.hand_poses[mask],
                contact_anchors=None if entry.contact_anchors is None else entry.contact_anchors[mask],
                disc_scores=entry.disc_scores[mask], indices=entry.item.first + np.flatnonzero(mask),
            ))
        return replace(work, sampled=tuple(out))


@dataclass
class SimulateStage:
    """Label a shard's candidates in the trial backend (one CPU; the engine is built once per worker)."""

    backend: str
    protocol_json: str
    #: The registered hand simulated (the round generator's hand).
    hand: str = "shadow"
    name: str = "simulate"
    resources: Resources = field(default_factory=lambda: Resources(cpus=1.0))
    _engine: object = field(default=None, init=False, repr=False)
    _objects: InstanceCache = field(default_factory=InstanceCache, init=False, repr=False)

    def setup(self) -> None:
        if self._engine is None:
            from workers.trials import make_backend, protocol_from_json

            self._engine = make_backend(self.backend, protocol_from_json(self.protocol_json), hand=self.hand)

    def process(self, work: ShardWork) -> ShardWork:
        self.setup()
        job = work.job
        if job.generator.hand != self.hand:
            raise BadInput(f"shard {job.shard} is for hand {job.generator.hand!r}, this worker simulates {self.hand!r}")
        tables, errors, trials = list(work.tables), list(work.errors), work.trials
        for entry in work.sampled:
            item = entry.item
            if entry.error is not None:
                errors.append(ErrorRecord("sample", f"{item.object_name}@{item.scale:g}", entry.error, item.object_id))
                continue
            if len(entry.hand_poses) == 0:  # a scorer kept none of this draw
                continue
            try:
                obj = self._objects.get(job.root_uri, job.object_for(item))
                labels = self._engine.run(obj, entry.hand_poses)
                trials += len(entry.hand_poses)
                table = shard_rows(job, item, entry, labels)
                tables.append(table)
                if job.record_mcap > 0:
                    errors.extend(_record_some(job, self._engine, obj, table))
            except Exception as exc:
                errors.append(
                    ErrorRecord("simulate", f"{item.object_name}@{item.scale:g}", f"{type(exc).__name__}: {exc}", item.object_id)
                )
        return replace(work, sampled=(), tables=tuple(tables), errors=tuple(errors), trials=trials)


@dataclass
class WriteStage:
    """Validate and write the shard and its quarantine (light: runs beside the simulation)."""

    name: str = "write"
    resources: Resources = field(default_factory=lambda: Resources(cpus=1.0))

    def process(self, work: ShardWork) -> ShardOutcome:
        return write_shard(work)


def round_chain(
    generator: GeneratorIdentity, backend: str, protocol_json: str, *, sample_gpus: float = 0.0,
    scorer: ScorerIdentity | None = None,
):
    """The declared chain of a labelling round: sample → [score] → simulate → write (add a stage here, and only here)."""
    from workers.stages import Chain

    stages = [SampleStage(generator, gpus=sample_gpus)]
    if scorer is not None:
        stages.append(ScoreStage(scorer))
    stages += [SimulateStage(backend, protocol_json, hand=generator.hand), WriteStage()]
    return Chain(tuple(stages))


def selected_for_recording(grasp_id_: str, fraction: float) -> bool:
    """A stable choice of about ``fraction`` of the grasps (by id, so reruns pick the same ones)."""
    return int(hashlib.sha256(grasp_id_.encode()).hexdigest()[:8], 16) < fraction * 0x100000000


def _record_some(job: ShardJob, backend, obj, table: pa.Table) -> list[ErrorRecord]:
    """Write the selected grasps' trials to ``mcap/round-KKKK/<grasp_id>.mcap`` under ROOT."""
    import tempfile
    from pathlib import Path

    from schemas.layout import MCAP
    from workers.mcap_recorder import default_direction, record_trial

    root = Root.open(job.root_uri)
    errors = []
    rows = table.select(["grasp_id", "hand_pose", "dir_held"]).to_pylist()
    for row in rows:
        if not selected_for_recording(row["grasp_id"], job.record_mcap):
            continue
        try:
            with tempfile.TemporaryDirectory() as scratch:
                local = Path(scratch) / "trial.mcap"
                record_trial(backend, obj, np.asarray(row["hand_pose"]), local, direction=default_direction(tuple(row["dir_held"])))
                root.write_bytes_atomic(MCAP.format(round=job.round, grasp_id=row["grasp_id"]), local.read_bytes())
        except Exception as exc:  # a recording is a debugging aid: losing one must not lose the labels
            errors.append(ErrorRecord("record-mcap", row["grasp_id"], f"{type(exc).__name__}: {exc}", obj.object_id))
    return errors


def _fixed(values: np.ndarray, value_type: pa.DataType, width: int) -> pa.FixedSizeListArray:
    flat = np.ascontiguousarray(values).reshape(-1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat, value_type), width)


def _hand_schema(hand_id: str) -> tuple[pa.Schema, str]:
    """The ``grasps`` schema of a hand's rows and the hand's 16-hex MJCF digest."""
    from ugg.hand.registry import get_hand

    hand = get_hand(hand_id)
    return grasps_schema(hand.n_joints), hand.identity["digest"]


def shard_rows(job: ShardJob, item: WorkItem, entry: ItemCandidates, labels) -> pa.Table:
    """The ``grasps`` rows of one labelled draw (of the round generator's hand)."""
    index = np.arange(item.first, item.first + item.count) if entry.indices is None else np.asarray(entry.indices)
    n = len(index)
    poses = np.asarray(entry.hand_poses, np.float32)
    if len(poses) != n or len(labels) != n:
        raise BadInput(f"{n} candidates expected, got {len(poses)} poses and {len(labels)} labels")
    if entry.contact_anchors is None:
        anchors = pa.nulls(n, GRASPS.field("contact_anchors").type)
    else:
        anchors = _fixed(np.asarray(entry.contact_anchors, np.float32), pa.float32(), 3 * N_CONTACTS)
    scores = pa.nulls(n, pa.float32()) if entry.disc_scores is None else pa.array(np.asarray(entry.disc_scores, np.float32))
    identity = job.generator
    schema, hand_digest = _hand_schema(identity.hand)
    columns = {
        "grasp_id": [grasp_id(item.object_id, item.scale, identity.key, job.round, item.seed, int(i)) for i in index],
        "object_id": [item.object_id] * n,
        "object_name": [item.object_name] * n,
        "scale": pa.array(np.full(n, item.scale, np.float32)),
        "round": pa.array(np.full(n, job.round, np.int32)),
        "shard": pa.array(np.full(n, job.shard, np.int32)),
        "generator": [identity.id] * n,
        "generator_params": [identity.params_json] * n,
        "seed": pa.array(np.full(n, item.seed, np.int64)),
        "hand": [identity.hand] * n,
        "hand_digest": [hand_digest] * n,
        "hand_pose": _fixed(poses, pa.float32(), poses.shape[1]),
        "contact_anchors": anchors,
        "disc_score": scores,
        **labels.arrow_columns(),
    }
    return pa.Table.from_pydict({f.name: columns[f.name] for f in schema}, schema=schema)


def write_shard(work: ShardWork) -> ShardOutcome:
    """Write the quarantine, then the validated shard, both atomically; the shard's metadata ties it to the round."""
    job = work.job
    schema = _hand_schema(job.generator.hand)[0]
    table = pa.concat_tables(work.tables) if work.tables else schema.empty_table()
    metadata = {
        **schema.metadata, INPUTS_DIGEST_KEY: job.inputs_digest.encode(), SHARD_KEY: f"{job.part}/{job.shard}".encode(),
    }
    table = validate(table.replace_schema_metadata(metadata), "grasps")
    root = Root.open(job.root_uri)
    write_shard_errors(root, job.errors_path, list(work.errors))
    data = root.write_table_atomic(job.path, table)
    return ShardOutcome(
        part=job.part,
        shard=job.shard,
        path=job.path,
        rows=table.num_rows,
        successes=int(np.asarray(table.column("success")).sum()) if table.num_rows else 0,
        sha256=hashlib.sha256(data).hexdigest(),
        sim_time_s=float(np.asarray(table.column("sim_time_s")).sum()) if table.num_rows else 0.0,
        trials=work.trials,
        errors=tuple(work.errors),
    )


def read_shard_identity(root: Root, path: str) -> tuple[str | None, str]:
    """(inputs digest recorded in a shard file or None if unreadable, sha256 of its bytes)."""
    import io

    import pyarrow.parquet as pq

    data = root.read_bytes(path)
    sha = hashlib.sha256(data).hexdigest()
    try:
        metadata = pq.read_schema(io.BytesIO(data)).metadata or {}
    except Exception:
        return None, sha
    digest = metadata.get(INPUTS_DIGEST_KEY)
    return (digest.decode() if digest else None), sha


def shard_stats(root: Root, path: str) -> tuple[int, int, float]:
    """(rows, successes, total sim time) of an existing shard file."""
    table = root.read_table(path)
    if not table.num_rows:
        return 0, 0, 0.0
    return table.num_rows, int(np.asarray(table.column("success")).sum()), float(np.asarray(table.column("sim_time_s")).sum())
