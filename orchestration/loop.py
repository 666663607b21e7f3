"""``ugg-pipeline loop``: generate → label → train-disc → train-gen, round after round, resumably.

Loop round k labels into dataset round ``first_round + k`` (the first free
round when the loop began, recorded in the loop manifest) and runs four
steps, each recorded in ``loops/<name>/_loop.json``
(``schemas.loop_manifest``):

``label``
    the round engine (``orchestration.rounds.run_round``): round 0 samples
    with the loop's ``generator`` (the seed optimiser by default), round k > 0
    with generator k − 1 (``ugg:DIR`` of the previous train-gen output) and,
    with ``keep``, keeps the top ``keep`` of each (object, scale)'s candidates
    by discriminator k − 1 (``--disc DIR --keep n``).
``train-disc``
    ``orchestration.train_disc`` on every row of the loop's rounds so far,
    warm-started from discriminator k − 1.
``train-gen``
    ``orchestration.train_gen`` on the successful, error-free rows of the
    loop's rounds so far, warm-started from generator k − 1.
``report``
    the round's numbers as JSON, the round's HTML page (its rows, its
    discriminator's Fig. 8, 3D views) and the loop's page (every round so
    far, held-out objects marked), by ``orchestration.report_html``.

Held-out objects (a given list of ids or names, or a seeded fraction chosen
with ``workers.training_data.split_objects``'s hash) are fixed once round 0
has catalogued the loop's objects, recorded in the manifest, labelled every
round (so success on them is measured) and passed to both trainers as
``held_out``, so they never train.

Resume: each step is itself resumable (the round engine skips written
shards; the trainers continue from their last train state), so a killed
driver reruns the step it was in and skips every step marked ``done``
whose checkpoint is still there with its recorded weights hash. A finished
loop's rerun does nothing and says so; a rerun with other inputs is refused
in one line unless ``force``, which starts the loop over into the same
dataset rounds. With ``patience`` P the loop stops once the round success
(every labelled, error-free row of the round) has not risen above its best
for P rounds.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from schemas.layout import (
    LOOP_CHECKPOINT,
    LOOP_LEASE,
    LOOP_MANIFEST,
    LOOP_REPORT,
    LOOP_ROUND_REPORT,
    LOOP_ROUND_SUMMARY,
)
from schemas.loop_manifest import LOOP_STEPS, LoopManifest, LoopRound, StepRecord, digest_of
from ugg.errors import BadInput
from ugg.hand.registry import DEFAULT_HAND
from workers.storage import Root, public_uri

#: Discriminator metrics copied into the loop manifest (the rest stay in the checkpoint's config.json).
_DISC_METRICS = ("rows", "positive_rate", "roc_auc", "accuracy", "expected_calibration_error")


class LoopConflict(BadInput):
    """The loop exists with other inputs."""


@dataclass(frozen=True)
class LoopRequest:
    """What ``ugg-pipeline loop`` asks for. ``rounds`` and ``patience`` say how far, ``shards``,
    ``train_workers``, ``address`` and ``force`` how; everything else (:meth:`inputs`) fixes what the loop makes."""

    root: str
    objects: str
    rounds: int
    name: str = "default"
    preset: str = "cpu"
    generator: str = "seed"
    candidates_per_object: int = 4
    keep: int | None = None
    #: Object ids or names that never train; or, when empty, a seeded ``held_out_fraction`` of the objects.
    held_out: tuple[str, ...] = ()
    held_out_fraction: float | None = None
    patience: int | None = None
    scales: tuple[float, ...] = (0.08, 0.10)
    backend: str = "sapien"
    protocol: str | None = None
    seed: int = 0
    shards: int = 8
    #: Diffusion steps of each train-gen (the VAEs' scale with it); ``None``: the preset's.
    gen_steps: int | None = None
    #: Batch size of each train-gen (it needs at least one batch of successful rows to train).
    gen_batch_size: int = 32
    disc_epochs: int = 20
    #: Overrides for sampling the trained generators, as in ``ugg:DIR,KEY=VALUE,...`` (e.g. ``steps=20,tta_steps=50``).
    sampling: str = ""
    force: bool = False
    #: Ray Train workers of the trainers when ``address`` names a cluster.
    train_workers: int = 1
    address: str | None = None
    #: The registered hand of every round, discriminator and generator of the loop.
    hand: str = "shadow"

    def inputs(self) -> dict[str, Any]:
        """What fixes the loop's rounds and checkpoints, as JSON-native data."""
        return {
            "objects": self.objects, "generator": self.generator, "preset": self.preset,
            "candidates_per_object": self.candidates_per_object, "keep": self.keep,
            "held_out": list(self.held_out), "held_out_fraction": self.held_out_fraction, "scales": [float(s) for s in self.scales], "backend": self.backend,
            "protocol": self.protocol, "seed": self.seed, "gen_steps": self.gen_steps,
            "gen_batch_size": self.gen_batch_size, "disc_epochs": self.disc_epochs, "sampling": self.sampling,
            # Recorded only for another hand than the default, so a ShadowHand loop's inputs stay what they were.
            **({"hand": self.hand} if self.hand != DEFAULT_HAND else {}),
        }


@dataclass
class LoopOutcome:
    """What a call did: the manifest as it ended, how many steps ran, and the line that says so."""

    manifest: LoopManifest
    steps_run: int
    line: str

    @property
    def nothing_to_do(self) -> bool:
        return self.steps_run == 0


def _now() -> str:
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")


def read_loop_manifest(root: Root, name: str) -> LoopManifest | None:
    path = LOOP_MANIFEST.format(name=name)
    if not root.exists(path):
        return None
    return LoopManifest.from_json(root.read_bytes(path).decode(), source=root.path(path))


def write_loop_manifest(root: Root, manifest: LoopManifest) -> LoopManifest:
    manifest = dataclasses.replace(manifest, updated_at=_now())
    manifest.check()
    root.write_bytes_atomic(LOOP_MANIFEST.format(name=manifest.name), manifest.to_json().encode())
    return manifest


def check_loop_name(name: str) -> None:
    """A loop name is one folder name: letters, digits, ``-``, ``_``, ``.`` (not starting with a dot)."""
    import re

    if not re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.-]*", name):
        raise BadInput(f"loop name {name!r}: use letters, digits, '-', '_' and '.' (one folder name)")


def check_held_out(objects: str, held_out: tuple[str, ...]) -> None:
    """Each ``--held-out`` token names one of the loop's sources or has the form of an object id (ids are
    known only once the objects are catalogued, so those are checked after round 0's label)."""
    import re

    from ugg.conventions import OBJECT_ID_HEX
    from ugg.objects.sources import resolve_objects

    names = {source.name for source in resolve_objects(objects)}
    for token in held_out:
        if token not in names and not re.fullmatch(f"[0-9a-f]{{{OBJECT_ID_HEX}}}", token):
            raise BadInput(f"{token!r} is neither an object id nor the name of one of the loop's objects "
                             f"({', '.join(sorted(names)[:8])}{', ...' if len(names) > 8 else ''})")


def sampling_spec(directory: str, sampling: str) -> str:
    """The spec that samples the generator checkpointed in ``directory`` with the loop's ``sampling``
    overrides (``KEY=VALUE,...``)."""
    from ugg.generators import GeneratorSpec

    overrides = GeneratorSpec.parse(f"ugg:,{sampling}").overrides if sampling else ()
    return GeneratorSpec("ugg", directory, overrides).format()


def check_sampling(sampling: str) -> None:
    """``sampling`` parses as the trained generators' overrides (``ugg:DIR,KEY=VALUE``), checked without a checkpoint."""
    if not sampling:
        return
    from ugg.gen.generator import UGGParams
    from ugg.generators import GeneratorSpec
    from ugg.generators.registry import ugg_overrides

    values = ugg_overrides(GeneratorSpec.parse(sampling_spec("DIR", sampling)), quoted=sampling)
    try:
        UGGParams(checkpoint="-", **values)
    except ValueError as exc:
        raise BadInput(f"{sampling!r}: {exc}") from None


def loop_lease(root: Root, name: str):
    """The lease a loop's driver holds (one driver per loop name)."""
    from workers.lease import Lease

    return Lease(root, LOOP_LEASE.format(name=name), what=f"loop {name}")


def run_loop(
    request: LoopRequest,
    *,
    runner,
    log: Callable[[str], None] = print,
    on_event: Callable[[str, dict], None] = lambda kind, info: None,
) -> LoopOutcome:
    """Run (or resume) the loop of ``request`` up to ``request.rounds`` rounds; see the module docstring.

    Raises ``LoopConflict`` for other inputs without ``force`` and ``LeaseHeld`` while another driver runs it."""
    check_loop_name(request.name)
    check_sampling(request.sampling)
    if request.keep is not None and request.keep > request.candidates_per_object:
        raise BadInput(f"--keep {request.keep} is more than --candidates-per-object {request.candidates_per_object}")
    root = Root.open(request.root)
    with loop_lease(root, request.name):
        return _Loop(request, root, runner, log, on_event).run()


class _Loop:
    def __init__(self, request: LoopRequest, root: Root, runner, log, on_event) -> None:
        self.request, self.root, self.runner, self.log, self.on_event = request, root, runner, log, on_event
        self.name = request.name
        self.steps_run = 0

    # --- the manifest ---------------------------------------------------------------
    def _open_manifest(self) -> LoopManifest:
        from workers.dataset import Dataset

        inputs = self.request.inputs()
        digest = digest_of(inputs)
        manifest = read_loop_manifest(self.root, self.name)
        if manifest is not None and manifest.inputs_digest != digest:
            changed = sorted(k for k in set(inputs) | set(manifest.inputs) if inputs.get(k) != manifest.inputs.get(k))
            if not self.request.force:
                raise LoopConflict(f"loop {self.name!r} in {self.root.public_uri} was made from other inputs (differs in: "
                                   f"{', '.join(changed)}); use another --name, or --force to start it over")
            self.log(f"loop {self.name}: --force: starting over into dataset rounds {manifest.first_round}.. "
                     f"(differs in: {', '.join(changed)})")
            self._remove_checkpoints(manifest)
            manifest = LoopManifest(self.name, inputs, digest, manifest.first_round, created_at=_now(),
                                    replace_rounds=True)
            return write_loop_manifest(self.root, manifest)
        if manifest is None:
            existing = Dataset(self.root).rounds()
            first = max(existing) + 1 if existing else 0
            manifest = LoopManifest(self.name, inputs, digest, first, created_at=_now())
            return write_loop_manifest(self.root, manifest)
        return manifest

    def _remove_checkpoints(self, manifest: LoopManifest) -> None:
        for loop_round in manifest.rounds:
            for kind in ("disc", "gen"):
                self.root.remove_tree(LOOP_CHECKPOINT.format(name=self.name, round=loop_round.round, kind=kind))

    def _path(self, relative: str) -> str:
        """Where a root-relative path is for the trainers and reports: a local path or a store URI."""
        return self.root.uri_of(relative)

    def _save(self, manifest: LoopManifest) -> LoopManifest:
        self.manifest = write_loop_manifest(self.root, manifest)
        return self.manifest

    # --- the driver -----------------------------------------------------------------
    def run(self) -> LoopOutcome:
        self.manifest = self._open_manifest()
        wanted = self.request.rounds
        for index in range(wanted):
            for step in LOOP_STEPS:
                self._step(index, step)
            reason = self._stop_reason(index)
            if reason is not None:
                self._set_status("stopped", reason)
                where = self.manifest.rounds[index].round
                return self._outcome(f"loop {self.name} stopped early after dataset round {where}: {reason}"
                                     + ("; nothing to do" if not self.steps_run else ""))
        if all(r.done for r in self.manifest.rounds):
            self._set_status("complete", None)
        first = self.manifest.first_round
        if not self.steps_run:
            return self._outcome(f"loop {self.name}: all {_count(wanted, 'round')} done (dataset rounds "
                                 f"{first}..{first + wanted - 1}); nothing to do")
        return self._outcome(f"loop {self.name}: {_count(wanted, 'round')} done; {_count(self.steps_run, 'step')} "
                             f"run this time")

    def _set_status(self, status: str, stop_reason: str | None) -> None:
        """Record the loop's status, writing the manifest only when it changes (a rerun that does nothing writes nothing)."""
        if (self.manifest.status, self.manifest.stop_reason) != (status, stop_reason):
            self._save(dataclasses.replace(self.manifest, status=status, stop_reason=stop_reason))

    def _outcome(self, line: str) -> LoopOutcome:
        return LoopOutcome(self.manifest, self.steps_run, line)

    def _verified(self, record: StepRecord) -> bool:
        """A ``done`` step whose outputs are still there: a checkpoint with its recorded weights hash."""
        if record.status != "done":
            return False
        folder = record.outputs.get("dir")
        if folder is None:
            return True
        try:
            recorded = json.loads(self.root.read_bytes(f"{folder}/config.json"))["weights_sha256"]
        except (OSError, ValueError, KeyError):
            return False
        return recorded == record.outputs.get("weights_sha256") and self.root.exists(f"{folder}/model.safetensors")

    def _step(self, index: int, step: str) -> None:
        loop_round = self.manifest.round_of(index)
        record = loop_round.step(step)
        total = self.request.rounds
        where = f"loop {self.name} round {index + 1}/{total} (dataset round {loop_round.round}) {step}"
        if self._verified(record):
            return
        if record.status == "done":
            self.log(f"{where}: its checkpoint is gone or changed; running it again")
        run = {"label": self._label, "train-disc": self._train_disc, "train-gen": self._train_gen,
               "report": self._report}[step]
        inputs = self._step_inputs(loop_round, step)
        resumed = record.status == "running"
        record = dataclasses.replace(record, status="running", inputs_digest=digest_of(inputs), started_at=_now(),
                                     finished_at=None)
        manifest = self.manifest.with_round(loop_round.with_step(record))
        self._save(dataclasses.replace(manifest, status="running", stop_reason=None))
        self.log(f"{where}: {'resuming' if resumed else 'starting'}")
        started = time.perf_counter()
        outputs = run(loop_round)
        seconds = time.perf_counter() - started
        record = dataclasses.replace(record, status="done", outputs=outputs, finished_at=_now(),
                                     seconds=record.seconds + seconds)
        self._save(self.manifest.with_round(self.manifest.round_of(index).with_step(record)))
        self.steps_run += 1
        self.log(f"{where}: done in {seconds:.1f} s{_describe(step, outputs)}")

    # --- what each step is made from --------------------------------------------------
    def _loop_rounds(self, loop_round: LoopRound) -> list[int]:
        return list(range(self.manifest.first_round, loop_round.round + 1))

    def _step_inputs(self, loop_round: LoopRound, step: str) -> dict[str, Any]:
        """The digestible inputs of a step: the loop's inputs, the round, and what earlier steps made."""
        previous = self.manifest.round_of(loop_round.index - 1) if loop_round.index > 0 else None
        # "stage" and "stages" are the v1 keys, kept so that recorded digests stay valid.
        inputs: dict[str, Any] = {"loop": self.manifest.inputs_digest, "round": loop_round.round, "stage": step}
        if step == "label" and previous is not None:
            inputs["generator"] = previous.step("train-gen").outputs.get("weights_sha256")
            inputs["disc"] = previous.step("train-disc").outputs.get("weights_sha256")
        elif step in ("train-disc", "train-gen"):
            inputs["held_out"] = list(self.manifest.held_out_objects or ())
            inputs["rows"] = [self.manifest.round_of(i).step("label").outputs.get("round_inputs_digest")
                              for i in range(loop_round.index + 1)]
            if previous is not None:
                inputs["init_from"] = previous.step(step).outputs.get("weights_sha256")
        elif step == "report":
            inputs["stages"] = [loop_round.step(s).outputs for s in LOOP_STEPS[:-1]]
        return inputs

    def _checkpoint(self, round_index: int, kind: str) -> str:
        return LOOP_CHECKPOINT.format(name=self.name, round=round_index, kind=kind)

    def _previous(self, loop_round: LoopRound, kind: str) -> str | None:
        """The local folder of the previous round's checkpoint of ``kind`` (``disc`` or ``gen``)."""
        if loop_round.index == 0:
            return None
        # Named without credentials: the round manifest records it (as the generator or scorer spec), and
        # the workers read it with the environment's credentials.
        return public_uri(self._path(self._checkpoint(loop_round.round - 1, kind)))

    # --- the steps -------------------------------------------------------------------
    def _label(self, loop_round: LoopRound) -> dict[str, Any]:
        from orchestration.rounds import RoundConflict, RoundRequest, round_inputs, run_round

        request = self.request
        generator = request.generator
        disc = keep = None
        if loop_round.index > 0:
            generator = sampling_spec(self._previous(loop_round, "gen"), request.sampling)
            if request.keep is not None:
                disc, keep = self._previous(loop_round, "disc"), request.keep
        round_request = RoundRequest(
            root=self.root.uri, objects=request.objects, generator=generator, shards=request.shards,
            round=loop_round.round, candidates_per_object=request.candidates_per_object, scales=request.scales,
            backend=request.backend, protocol=request.protocol, seed=request.seed, disc=disc, keep=keep,
            hand=request.hand,
        )
        try:
            summary = run_round(round_request, runner=self.runner, on_event=self.on_event)
        except RoundConflict:
            if not self.manifest.replace_rounds:
                raise
            # A loop started over with --force replaces the rounds its earlier inputs made.
            summary = run_round(dataclasses.replace(round_request, force=True), runner=self.runner,
                                on_event=self.on_event)
        if summary.status != "complete":
            raise RuntimeError(f"round {loop_round.round} is not complete ({'; '.join(summary.quarantined[:3])}); "
                               f"rerun the loop to retry its shards")
        if self.manifest.held_out_objects is None:
            held_out = self._resolve_held_out(loop_round.round)
            self._save(dataclasses.replace(self.manifest, held_out_objects=held_out))
            self.log(f"loop {self.name}: {len(held_out)} held-out objects: {', '.join(held_out) or 'none'}")
        inputs, *_ = round_inputs(generator, request.backend, request.protocol, request.seed, disc, keep)
        return {"round": loop_round.round, "generator": inputs.generator,
                "generator_sha256": inputs.checkpoint_sha256 or inputs.generator_params.get("checkpoint"),
                "disc_sha256": None if inputs.scorer is None else inputs.scorer.get("weights_sha256"),
                "keep": keep, "round_inputs_digest": _portable_digest(inputs),
                **self._success(loop_round.round)}

    def _resolve_held_out(self, round_index: int) -> tuple[str, ...]:
        """The held-out object ids, from the objects round 0 drew: the given ids or names, else a seeded fraction."""
        from workers.dataset import Dataset
        from workers.training_data import split_objects

        dataset = Dataset(self.root)
        names: dict[str, str] = {}
        for part in dataset.manifest(round_index).parts:
            for draw in part.draws:
                names[draw.object_id] = draw.object_name
        request = self.request
        if request.held_out:
            held: set[str] = set()
            for token in request.held_out:
                matches = [oid for oid, name in names.items() if token in (oid, name)]
                if not matches:
                    raise BadInput(f"--held-out: {token!r} is none of the loop's objects "
                                     f"(names: {', '.join(sorted(set(names.values())))})")
                held.update(matches)
        elif request.held_out_fraction:
            held = set(split_objects(dataset, [round_index], request.seed, request.held_out_fraction).validation_objects)
        else:
            return ()
        if held >= set(names):
            raise BadInput("--held-out: every object of the loop would be held out; none would train")
        return tuple(sorted(held))

    def _success(self, round_index: int) -> dict[str, Any]:
        """Success on the round's error-free rows: all of them, the held-out objects' and the training objects'."""
        import numpy as np
        import pyarrow.compute as pc

        from workers.dataset import Dataset

        table = Dataset(self.root).grasps([round_index], ["object_id", "success", "success_all6"],
                                          pc.field("status") == "ok")
        ids = np.asarray(table.column("object_id").to_pylist(), dtype=object)
        success = np.asarray(table.column("success").to_pylist(), dtype=bool)
        all6 = np.asarray(table.column("success_all6").to_pylist(), dtype=bool)
        held = np.isin(ids, list(self.manifest.held_out_objects or ()))

        def side(mask) -> dict[str, Any]:
            rows = int(mask.sum())
            return {"rows": rows, "success": float(success[mask].mean()) if rows else None,
                    "success_all6": float(all6[mask].mean()) if rows else None}

        everything = side(np.ones(len(ids), dtype=bool))
        return {**everything, "held_out": side(held), "train": side(~held)}

    def _train_disc(self, loop_round: LoopRound) -> dict[str, Any]:
        from orchestration.train_disc import DiscTrainRequest, train_disc

        request = self.request
        out = self._checkpoint(loop_round.round, "disc")
        result = train_disc(DiscTrainRequest(
            root=self.root.uri, rounds=tuple(self._loop_rounds(loop_round)), label="success",
            epochs=request.disc_epochs, out=self._path(out), seed=request.seed,
            held_out=tuple(self.manifest.held_out_objects or ()), init_from=self._previous(loop_round, "disc"),
            workers=request.train_workers, address=request.address, hand=request.hand,
        ), log=self._indented)
        document = json.loads(self.root.read_bytes(f"{out}/config.json"))
        return {"dir": out, "weights_sha256": document["weights_sha256"],
                "metrics": {k: document["metrics"].get(k) for k in _DISC_METRICS},
                "validation_objects": result["split"]["validation_objects"]}

    def _train_gen(self, loop_round: LoopRound) -> dict[str, Any]:
        from orchestration.train_gen import GenTrainRequest, train_gen

        request = self.request
        out = self._checkpoint(loop_round.round, "gen")
        result = train_gen(GenTrainRequest(
            root=self.root.uri, rounds=tuple(self._loop_rounds(loop_round)), preset=request.preset,
            steps=request.gen_steps, out=self._path(out), seed=request.seed, batch_size=request.gen_batch_size,
            held_out=tuple(self.manifest.held_out_objects or ()), init_from=self._previous(loop_round, "gen"),
            workers=request.train_workers, address=request.address, hand=request.hand,
        ), log=self._indented)
        document = json.loads(self.root.read_bytes(f"{out}/config.json"))
        return {"dir": out, "weights_sha256": document["weights_sha256"]}

    def _report(self, loop_round: LoopRound) -> dict[str, Any]:
        per_round = self.per_round(upto=loop_round.index)
        summary_path = LOOP_ROUND_SUMMARY.format(name=self.name, round=loop_round.round)
        summary = {"loop": self.name, "held_out_objects": list(self.manifest.held_out_objects or ()),
                   "round": per_round[-1], "rounds": per_round}
        self.root.write_bytes_atomic(summary_path, (json.dumps(summary, indent=1, sort_keys=True) + "\n").encode())
        return {"summary": summary_path, **self._html(loop_round, per_round)}

    def _html(self, loop_round: LoopRound, per_round: list[dict]) -> dict[str, Any]:
        """The round's page (its rows, its discriminator's Fig. 8) and the loop's page (every round so far)."""
        from orchestration.report_html import render_report, render_round_report, round_tables

        held_out = tuple(self.manifest.held_out_objects or ())
        disc_dir = self._path(self._checkpoint(loop_round.round, "disc"))
        round_page = LOOP_ROUND_REPORT.format(name=self.name, round=loop_round.round)
        render_round_report(self.root.uri, loop_round.round, self._path(round_page), held_out_objects=held_out,
                            disc_dir=disc_dir, seed=self.request.seed)
        loop_page = LOOP_REPORT.format(name=self.name)
        facts = {"loop": self.name, "objects": self.request.objects, "rounds": f"{loop_round.index + 1} of "
                 f"{self.request.rounds}", "preset": self.request.preset, "round 0 generator": self.request.generator,
                 "keep": self.request.keep if self.request.keep is not None else "all"}
        plotted = [{key: value for key, value in row.items() if not isinstance(value, str)} for row in per_round]
        from workers.dataset import Dataset

        latest = round_tables(Dataset(self.root), loop_round.round, held_out)
        render_report(self._path(loop_page), f"Loop {self.name}", latest, self.root.uri, self._loop_rounds(loop_round),
                      held_out_objects=held_out, disc_dir=disc_dir, per_round=plotted, facts=facts, page="loop",
                      numbers_heading=f"Numbers of the latest round (dataset round {loop_round.round})",
                      seed=self.request.seed)
        return {"round_html": round_page, "loop_html": loop_page}

    def per_round(self, upto: int | None = None) -> list[dict[str, Any]]:
        """One flat row per loop round so far: success (all, held-out and training objects), the
        discriminator's validation AUC, the checkpoints' hashes and the seconds of each step."""
        rows = []
        for loop_round in self.manifest.rounds[: None if upto is None else upto + 1]:
            label = loop_round.step("label").outputs
            disc = loop_round.step("train-disc").outputs
            rows.append({
                "round": loop_round.round, "loop_round": loop_round.index, "generator": label.get("generator"),
                "rows": label.get("rows"), "success": label.get("success"),
                "success_all6": label.get("success_all6"),
                "success_held_out": (label.get("held_out") or {}).get("success"),
                "success_train": (label.get("train") or {}).get("success"),
                "disc_roc_auc": (disc.get("metrics") or {}).get("roc_auc"),
                # What the AUC was measured on, so that the page can say when it is too little to mean much.
                "disc_rows": (disc.get("metrics") or {}).get("rows"),
                "disc_positive_rate": (disc.get("metrics") or {}).get("positive_rate"),
                "disc_sha256": disc.get("weights_sha256"),
                "gen_sha256": loop_round.step("train-gen").outputs.get("weights_sha256"),
                **{f"{s.step}_s": round(s.seconds, 1) for s in loop_round.steps if s.status == "done"},
            })
        return rows

    def _stop_reason(self, index: int) -> str | None:
        rounds = self.manifest.rounds[: index + 1]
        return early_stop_reason([r.step("label").outputs.get("success") for r in rounds], self.request.patience,
                                 [r.round for r in rounds])

    def _indented(self, message: str) -> None:
        self.log(f"  {message}")


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _portable_digest(inputs) -> str:
    """The digest of a round's inputs without where its discriminator lies (the round engine records the
    folder beside its weights hash): the same loop in another root has the same digests."""
    data = dataclasses.asdict(inputs)
    if data.get("scorer"):
        data["scorer"] = {key: value for key, value in data["scorer"].items() if key != "disc"}
    return digest_of(data)


def early_stop_reason(success_by_round: list[float | None], patience: int | None,
                      rounds: list[int] | None = None) -> str | None:
    """Why to stop after the last of ``success_by_round``: no round since the best one (the first to
    reach the highest success; a round with no rows counts as 0) has risen above it for ``patience`` rounds.
    ``rounds`` are the rounds' numbers for the message (default 0, 1, ...)."""
    if patience is None or not success_by_round:
        return None
    rates = [rate or 0.0 for rate in success_by_round]
    labels = list(rounds) if rounds is not None else list(range(len(rates)))
    best = max(range(len(rates)), key=lambda i: (rates[i], -i))
    last = len(rates) - 1
    if last - best < patience:
        return None
    return (f"success has not risen for {_count(patience, 'round')} (best {100 * rates[best]:.1f} % in round "
            f"{labels[best]}; round {labels[last]}: {100 * rates[last]:.1f} %)")


def _describe(step: str, outputs: dict[str, Any]) -> str:
    """The one-line gist of a step's outputs for the progress line."""
    def pct(value) -> str:
        return "-" if value is None else f"{100 * value:.1f} %"

    if step == "label":
        return (f": {outputs['rows']} rows, success {pct(outputs['success'])} (held-out "
                f"{pct(outputs['held_out']['success'])}, train {pct(outputs['train']['success'])})")
    if step == "train-disc":
        auc = outputs["metrics"].get("roc_auc")
        return f": validation AUC {'-' if auc is None else f'{auc:.3f}'}, weights {outputs['weights_sha256'][:12]}"
    if step == "train-gen":
        return f": weights {outputs['weights_sha256'][:12]}"
    return f": {outputs.get('loop_html') or outputs['summary']}"
