"""The ``ugg-pipeline`` command line.

Heavy packages (torch, ray, sapien, pybullet, coacd, trimesh, pyarrow, plotly) are
imported inside the commands, so ``ugg-pipeline --help`` starts instantly.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import click

EXIT_BAD_INPUT = 2
EXIT_STRICT_ERRORS = 3
#: Another process holds the round's (or root's) lease: try again later (EX_TEMPFAIL, for schedulers).
EXIT_LOCKED = 75


@dataclass
class CliContext:
    quiet: bool
    debug: bool

    def say(self, message: str) -> None:
        if not self.quiet:
            click.echo(message, err=True)


def _parse_scales(text: str | None) -> tuple[float, ...]:
    from ugg.conventions import SCALES

    if not text:
        return SCALES
    try:
        scales = tuple(float(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise click.BadParameter(f"'{text}' is not a comma-separated list of numbers", param_hint="--scales") from None
    if not scales or any(not 0.0 < s < 1.0 for s in scales):
        raise click.BadParameter("scales are object radii in metres, each in (0, 1)", param_hint="--scales")
    return scales


def _runner(kind: str, address: str | None, workers: int | None, ctx: CliContext, announce: bool = True):
    """The stage runner for a command: inline in this process, or Ray (embedded or cluster).

    Ray's own start-up lines are kept out of the terminal unless ``--debug``;
    ``announce`` says which executor runs (``executor: ...``)."""
    import logging

    from orchestration.runner import InlineRunner, RayRunner

    if kind == "inline":
        return InlineRunner(), None
    from orchestration.runtime import cluster_address, start_ray

    session = start_ray(cluster_address(address), workers, log_level=logging.INFO if ctx.debug else logging.WARNING)
    where = f"Ray cluster {session.address}" if not session.embedded else f"embedded Ray on 127.0.0.1 ({session.cpus:g} CPUs)"
    if announce:
        ctx.say(f"executor: {where}")
    return RayRunner(), session


def _stop_ray(session) -> None:
    """Stop the Ray session a command started (``None``: it ran without one)."""
    if session is not None:
        from orchestration.runtime import stop_ray

        stop_ray(session)


def _table_console(stderr: bool = False):
    """A rich console for tables: the terminal's width on a terminal; piped, no width limit, so
    that ids and paths come out whole for grep and scripts."""
    from rich.console import Console

    stream = sys.stderr if stderr else sys.stdout
    if stream.isatty():
        return Console(stderr=stderr)
    return Console(stderr=stderr, width=100_000, no_color=True)


class _Progress:
    """A rich progress bar on stderr when it is a terminal (gone when done), else nothing; nothing with --quiet."""

    def __init__(self, description: str, quiet: bool):
        self._quiet = quiet
        self._description = description
        self._progress = None
        self._task = None

    def __enter__(self) -> _Progress:
        if not self._quiet and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                console=Console(stderr=True),
                transient=True,
            )
            self._progress.__enter__()
            self._task = self._progress.add_task(self._description, total=None)
        return self

    def update(self, done: int, total: int) -> None:
        if self._progress is not None:
            self._progress.update(self._task, completed=done, total=total)

    def __exit__(self, *exc) -> None:
        if self._progress is not None:
            self._progress.__exit__(*exc)


workers_option = click.option(
    "--workers", type=click.IntRange(min=1), default=None, help="CPUs of the embedded Ray (default: all of this machine)."
)
address_option = click.option(
    "--address",
    default=None,
    metavar="ADDR",
    help="Attach to this Ray cluster (default: $RAY_ADDRESS, else start an embedded Ray on 127.0.0.1).",
)
executor_option = click.option(
    "--executor",
    type=click.Choice(["ray", "inline"]),
    default="ray",
    show_default=True,
    help="'inline' runs every stage in this process, one item at a time (debugging).",
)
root_option = click.option(
    "--root", required=True, metavar="ROOT", help="Dataset root: a local folder or a pyarrow filesystem URI (s3://...)."
)

# Labelling options, shared by `label` and `loop` (a loop's rounds are labelled with them).
shards_option = click.option(
    "--shards", type=click.IntRange(min=1), default=8, show_default=True,
    help="Shards for the candidates this run adds (units of work and retry).",
)
candidates_option = click.option(
    "--candidates-per-object", type=click.IntRange(min=1), default=4, show_default=True,
    help="Candidates per object and scale the round should hold (raising it adds only the new ones).",
)
scales_option = click.option(
    "--scales", default="0.08,0.1", show_default=True, metavar="S1,S2,...", help="Object scales in metres."
)
backend_option = click.option("--backend", type=click.Choice(["sapien", "pybullet"]), default="sapien", show_default=True)
protocol_option = click.option("--protocol", default=None, metavar="ID", help="Trial protocol id (default: the current one).")
seed_option = click.option("--seed", type=int, default=0, show_default=True)


def _check_labelling_inputs(root: str, objects_spec: str, generator: str, backend: str, protocol: str | None,
                            scales: str) -> tuple[float, ...]:
    """The checks `label` and `loop` run before anything heavy: one `error:` line for bad input; the parsed scales."""
    from pipeline.inputs import check_backend, check_generator, check_objects, check_protocol, check_root

    check_root(root, must_exist=False)
    check_objects(objects_spec, "--objects")
    check_generator(generator)
    check_protocol(check_backend(backend), protocol)
    return _parse_scales(scales)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--quiet", "-q", is_flag=True, help="No progress bars or summaries on stderr (for scripts).")
@click.option("--debug", is_flag=True, help="Show full tracebacks on errors.")
@click.pass_context
def cli(click_ctx: click.Context, quiet: bool, debug: bool) -> None:
    """Generate, label and learn from dexterous ShadowHand grasps (UGG).

    Objects are normalised and decomposed with CoACD, candidate grasps are
    sampled from a generator, labelled by six-direction gravity trials in
    SAPIEN or PyBullet, and written as Parquet shards under ROOT.
    """
    click_ctx.obj = CliContext(quiet=quiet, debug=debug)


@cli.command()
def version() -> None:
    """Print the versions of this package, its schema and its engines."""
    from orchestration.package_versions import package_versions
    from schemas.version import SCHEMA_VERSION

    versions = package_versions()
    click.echo(f"ugg-pipeline {versions.pop('ugg-pipeline')} (schema {SCHEMA_VERSION})")
    for name, value in versions.items():
        click.echo(f"  {name} {value}")


@cli.group()
def objects() -> None:
    """Build and inspect the object catalogue."""


@objects.command("add")
@click.argument("source")
@root_option
@click.option("--scales", default=None, metavar="S1,S2,...", help="Object scales in metres (default: 0.06,0.08,0.1,0.12,0.15).")
@click.option("--seed", type=int, default=0, show_default=True, help="Base seed of the point clouds.")
@click.option("--coacd-timeout", type=click.FloatRange(min=0.1), default=None, help="Seconds CoACD may spend on one mesh before the convex-hull fallback.")
@click.option("--strict", is_flag=True, help="Exit non-zero when any mesh was quarantined.")
@workers_option
@address_option
@executor_option
@click.pass_obj
def objects_add(
    ctx: CliContext,
    source: str,
    root: str,
    scales: str | None,
    seed: int,
    coacd_timeout: float | None,
    strict: bool,
    workers: int | None,
    address: str | None,
    executor: str,
) -> None:
    """Prepare and decompose the meshes of SOURCE into the catalogue.

    SOURCE is 'builtin[:N]' (meshes shipped with pybullet_data), a mesh file or
    folder (.obj .stl .ply .off .glb, recursive), or 'dexgraspnet:DIR'
    (DexGraspNet's meshdata/<code>/coacd/decomposed.obj, used as they are).
    Bad meshes are quarantined under ROOT/errors/objects/ and the rest go on.
    """
    from pipeline.inputs import check_objects, check_root

    # Bad input fails here, in one line, before anything heavy is imported, Ray starts or ROOT is made.
    check_root(root, must_exist=False)
    check_objects(source, "SOURCE")
    parsed_scales = _parse_scales(scales)

    import dataclasses

    from orchestration.catalogue import add_objects
    from workers.decompose import CoacdParams

    coacd_params = CoacdParams() if coacd_timeout is None else dataclasses.replace(CoacdParams(), timeout_s=coacd_timeout)
    runner, session = _runner(executor, address, workers, ctx)
    try:
        with _Progress("prepare-decompose", ctx.quiet) as progress:
            report = add_objects(
                root,
                source,
                runner=runner,
                scales=parsed_scales,
                point_base_seed=seed,
                coacd_params=coacd_params,
                on_progress=progress.update,
            )
    finally:
        _stop_ray(session)
    ctx.say(
        f"objects: {report.requested} requested, {report.cached} cached, {report.prepared} prepared "
        f"({report.decomposed} decomposed, {report.fallbacks} convex-hull fallbacks), "
        f"{len(report.errors)} quarantined; {report.rows_written} rows written"
    )
    for error in report.errors:
        ctx.say(f"warning: quarantined {error.input}: {error.reason}")
    if report.errors and strict:
        raise SystemExit(EXIT_STRICT_ERRORS)


@objects.command("list")
@root_option
@click.option("--json", "as_json", is_flag=True, help="Print JSON lines instead of a table.")
def objects_list(root: str, as_json: bool) -> None:
    """List the catalogued objects, one line per object."""
    import json

    from pipeline.inputs import check_root

    check_root(root, must_exist=True)
    from orchestration.catalogue import list_objects

    entries = list_objects(root)
    if as_json:
        for entry in entries:
            click.echo(json.dumps(entry))
        return
    from rich.table import Table

    table = Table(title=f"{len(entries)} objects in {root}")
    for column in ("object_id", "name", "scales", "parts", "method", "watertight", "source"):
        # Ids and paths wrap on a narrow terminal instead of losing their ends to an ellipsis.
        table.add_column(column, overflow="fold")
    for e in entries:
        table.add_row(
            e["object_id"],
            e["name"],
            ",".join(f"{s:g}" for s in e["scales"]),
            str(e["parts_count"]),
            e["parts_method"],
            "yes" if e["watertight"] else "no",
            e["source"],
        )
    _table_console().print(table)


@cli.command()
@root_option
@click.option("--objects", "objects_spec", default="builtin:8", show_default=True, metavar="SOURCE", help="builtin[:N], a mesh file or folder, or dexgraspnet:DIR.")
@click.option("--generator", default="seed", show_default=True, metavar="GEN", help="seed[:KEY=VALUE,...] or dexgraspnet:DIR (replay recorded grasps).")
@shards_option
@click.option("--round", "round_index", type=click.IntRange(min=0), default=0, show_default=True)
@candidates_option
@scales_option
@backend_option
@protocol_option
@seed_option
@click.option("--force", is_flag=True, help="Replace a round that was made from other inputs.")
@click.option("--disc", default=None, metavar="DIR|default",
              help="Score every candidate with this discriminator checkpoint (the disc_score column).")
@click.option("--keep", type=click.IntRange(min=1), default=None, metavar="N",
              help="With --disc: simulate only the top N of each (object, scale)'s candidates drawn by this run.")
@click.option("--max-in-flight", type=click.IntRange(min=1), default=None, metavar="N",
              help="Shards submitted at once (default: one per worker, so none waits behind another worker's; twice that where sampling has its own GPU workers); bounds the driver's and object store's memory.")
@click.option("--record-mcap", type=click.FloatRange(0.0, 1.0), default=0.0, show_default=True, metavar="FRACTION",
              help="Also write this fraction of the trials as MCAP under ROOT/mcap/ (Foxglove).")
@click.option("--verbose", "-v", is_flag=True,
              help="Also the executor line, and the summary table when there was nothing to do.")
@click.option("--json", "as_json", is_flag=True, help="Print the round's summary as one JSON object on stdout.")
@workers_option
@address_option
@executor_option
@click.pass_obj
def label(
    ctx: CliContext,
    root: str,
    objects_spec: str,
    generator: str,
    shards: int,
    round_index: int,
    candidates_per_object: int,
    scales: str,
    backend: str,
    protocol: str | None,
    seed: int,
    force: bool,
    disc: str | None,
    keep: int | None,
    max_in_flight: int | None,
    record_mcap: float,
    verbose: bool,
    as_json: bool,
    workers: int | None,
    address: str | None,
    executor: str,
) -> None:
    """Sample candidates, label them in gravity trials and write Parquet shards.

    Safe to kill and rerun: completed shards are verified by sha256 and
    skipped; only missing or damaged shards are redone. A rerun that asks for
    more candidates, objects or scales labels only what is new.
    """
    import os

    # Bad input fails here, in one line, before anything heavy is imported, Ray starts or ROOT is made.
    parsed_scales = _check_labelling_inputs(root, objects_spec, generator, backend, protocol, scales)
    if keep is not None and disc is None:
        raise click.BadParameter("needs --disc: candidates are ranked by a discriminator", param_hint="--keep")
    if disc is not None:
        from workers.scorers import describe_scorer

        describe_scorer(disc, keep)
    if "://" in root or os.path.isdir(root):
        from orchestration.rounds import round_lease
        from workers.storage import Root

        round_lease(Root.open(root), round_index).check_free()  # refuse before Ray starts

    from orchestration.rounds import RoundRequest, run_round

    config = RoundRequest(
        root=root,
        objects=objects_spec,
        generator=generator,
        shards=shards,
        round=round_index,
        candidates_per_object=candidates_per_object,
        scales=parsed_scales,
        backend=backend,
        protocol=protocol,
        seed=seed,
        force=force,
        record_mcap=record_mcap,
        disc=disc,
        keep=keep,
    )
    runner, session = _runner(executor, address, workers, ctx, announce=verbose)
    if max_in_flight is not None and hasattr(runner, "max_in_flight"):
        runner.max_in_flight = max_in_flight
    try:
        with _StageProgress(ctx.quiet) as progress:
            summary = run_round(config, runner=runner, on_event=progress.event)
    finally:
        _stop_ray(session)
    if as_json:
        import json

        click.echo(json.dumps(summary.__dict__))
    if summary.nothing_to_do and not verbose:
        ctx.say(f"round {summary.round} already holds every requested candidate: nothing to do "
                f"({summary.rows} rows; --verbose for the summary, or reports/round-{summary.round:04d}.json)")
    elif not ctx.quiet:
        _print_summary(summary, root)
        if summary.nothing_to_do:
            ctx.say(f"round {summary.round} already holds every requested candidate: nothing to do")


@cli.command("eval")
@root_option
@click.option("--generator", required=True, metavar="GEN",
              help="seed[:KEY=VALUE,...], ugg[:DIR][,KEY=VALUE...] or dexgraspnet:DIR (a replay is scored like any generator).")
@click.option("--objects", "objects_spec", required=True, metavar="SOURCE", help="builtin[:N], a mesh file or folder, or dexgraspnet:DIR.")
@click.option("--disc", default=None, metavar="DIR|default",
              help="Score the candidates with this discriminator and add the 'disc' row: its top --keep of each (object, scale).")
@click.option("--keep", type=click.IntRange(min=1), default=None, metavar="N",
              help="With --disc: candidates the disc row keeps per (object, scale) (default: 3/4 of M, the paper's 30 of 40).")
@click.option("--candidates-per-object", type=click.IntRange(min=1), default=40, show_default=True, metavar="M",
              help="Candidates per object and scale.")
@click.option("--scales", default="0.08,0.1", show_default=True, metavar="S1,S2,...", help="Object scales in metres.")
@click.option("--backend", type=click.Choice(["sapien", "pybullet"]), default="sapien", show_default=True)
@click.option("--protocol", default=None, metavar="ID", help="Trial protocol id (default: the current one).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--name", default=None, metavar="NAME",
              help="The evaluation's folder ROOT/evals/NAME and report ROOT/reports/eval-NAME (default: generator id + digest).")
@click.option("--shards", type=click.IntRange(min=1), default=8, show_default=True, help="Shards per labelled round.")
@click.option("--json", "json_file", default=None, type=click.Path(dir_okay=False), metavar="FILE",
              help="Also write eval.json's content to FILE.")
@workers_option
@address_option
@executor_option
@click.pass_obj
def eval_command(ctx: CliContext, root: str, generator: str, objects_spec: str, disc: str | None, keep: int | None,
                 candidates_per_object: int, scales: str, backend: str, protocol: str | None, seed: int, name: str | None,
                 shards: int, json_file: str | None, workers: int | None, address: str | None, executor: str) -> None:
    """The paper's Table 1 for GEN on SOURCE: success, success_all6, Q1, max penetration, joint-angle entropy,
    with the breakdown rows raw, + TTA and + discriminator top-n.

    Candidates are labelled in a dataset of the evaluation's own (ROOT/evals/NAME, never mixed with
    training rounds); a rerun labels nothing new. Writes ROOT/reports/eval-NAME/eval.{json,md,png}.
    """
    import os

    from pipeline.inputs import bad, check_backend, check_generator, check_objects, check_protocol, check_root

    check_root(root, must_exist=False)
    check_objects(objects_spec, "--objects")
    check_generator(generator)
    check_protocol(check_backend(backend), protocol)
    parsed_scales = _parse_scales(scales)
    if keep is not None and disc is None:
        raise click.BadParameter("needs --disc: candidates are ranked by a discriminator", param_hint="--keep")
    if keep is not None and keep > candidates_per_object:
        raise click.BadParameter(f"keeps {keep} of {candidates_per_object} candidates: at most --candidates-per-object",
                                 param_hint="--keep")
    if disc is not None:
        from workers.scorers import describe_scorer

        try:
            describe_scorer(disc, keep)
        except ValueError as exc:
            raise bad("--disc", str(exc)) from None
    from orchestration.evaluate import (
        EvalRequest,
        check_name,
        eval_name,
        eval_root_uri,
        plan_rows,
        report_paths,
        run_eval,
    )

    if name is not None:
        try:
            check_name(name)
        except ValueError as exc:
            raise bad("--name", str(exc)) from None
    request = EvalRequest(root=root, generator=generator, objects=objects_spec, disc=disc, keep=keep,
                          candidates_per_object=candidates_per_object, scales=parsed_scales, backend=backend,
                          protocol=protocol, seed=seed, name=name, shards=shards)
    rows = plan_rows(request)
    evaluation = eval_name(request, rows)
    if "://" in root or os.path.isdir(root):
        from orchestration.rounds import round_lease
        from workers.storage import Root

        eval_root = Root.open(eval_root_uri(Root.open(root).uri, evaluation))
        for row in rows:
            round_lease(eval_root, row.round).check_free()  # refuse before Ray starts
    runner, session = _runner(executor, address, workers, ctx, announce=False)
    try:
        with _StageProgress(ctx.quiet) as progress:
            document = run_eval(request, runner=runner, on_event=progress.event, log=ctx.say)
    finally:
        _stop_ray(session)
    import json

    if json_file:
        from pathlib import Path

        target = Path(json_file)
        temporary = target.with_name(f".{target.name}.tmp-{os.getpid()}")
        temporary.write_text(json.dumps(document, indent=2) + "\n")
        temporary.replace(target)
    paths = report_paths(root, document["name"])
    if not ctx.quiet:
        from orchestration.evaluate import markdown_table

        click.echo(markdown_table(document), err=True)
    ctx.say(f"report: {paths['json']} (and eval.md, eval.png)")


def _parse_model_json(text: str | None) -> dict:
    """``--model``'s JSON object of discriminator config fields, checked against the config ({} when absent)."""
    import json

    if text is None:
        return {}
    try:
        values = json.loads(text)
    except json.JSONDecodeError as error:
        raise click.BadParameter(f"not JSON ({error})", param_hint="--model") from None
    if not isinstance(values, dict):
        raise click.BadParameter("must be a JSON object of model config fields", param_hint="--model")
    from ugg.disc.model import DiscriminatorConfig

    try:
        DiscriminatorConfig.with_overrides(values)
    except (TypeError, ValueError) as error:
        raise click.BadParameter(str(error), param_hint="--model") from None
    return values


def _parse_rounds(text: str | None) -> tuple[int, ...] | None:
    if not text:
        return None
    try:
        rounds = tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise click.BadParameter(f"'{text}' is not a comma-separated list of round numbers", param_hint="--rounds") from None
    if not rounds or any(r < 0 for r in rounds):
        raise click.BadParameter("round numbers are non-negative integers", param_hint="--rounds")
    return rounds


@cli.command("train-disc")
@root_option
@click.option("--rounds", default=None, metavar="K1,K2,...", help="Rounds to train from (default: all).")
@click.option("--label", "label_column", type=click.Choice(["success", "success_all6"]), default="success", show_default=True)
@click.option("--epochs", type=click.IntRange(min=1), default=20, show_default=True)
@click.option("--batch-size", type=click.IntRange(min=2), default=64, show_default=True)
@click.option("--validation-fraction", type=click.FloatRange(0.01, 0.9), default=0.2, show_default=True,
              help="Share of the objects held out (split by object, never by row).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds the split and the batch order.")
@click.option("--out", default=None, metavar="DIR", help="Checkpoint folder (default: ROOT/checkpoints/disc/<label>-<data digest>).")
@click.option("--ray-workers", type=click.IntRange(min=1), default=1, show_default=True, help="Ray Train workers (with --address).")
@click.option("--version", "version_number", type=click.IntRange(min=1), default=None, metavar="N",
              help="Train on exactly the files of dataset version N (checked by sha256).")
@click.option("--model", "model_json", default=None, metavar="JSON",
              help='Model config fields in place of the defaults, e.g. \'{"hand_geometry": "pose"}\'.')
@address_option
@click.pass_obj
def train_disc(ctx: CliContext, root: str, rounds: str | None, label_column: str, epochs: int, batch_size: int,
               validation_fraction: float, seed: int, out: str | None, ray_workers: int, version_number: int | None,
               model_json: str | None, address: str | None) -> None:
    """Train the physics discriminator from ROOT's labelled shards (resumes after a kill).

    Locally it runs plain torch on the CPU; with --address (or RAY_ADDRESS) the same
    training function runs on Ray Train's TorchTrainer.
    """
    import json

    from pipeline.inputs import check_root

    check_root(root, must_exist=True)
    from orchestration.runtime import cluster_address
    from orchestration.train_disc import DiscTrainRequest
    from orchestration.train_disc import train_disc as run

    model = _parse_model_json(model_json)
    request = DiscTrainRequest(root=root, rounds=_parse_rounds(rounds), label=label_column, epochs=epochs, out=out,
                               seed=seed, validation_fraction=validation_fraction, batch_size=batch_size,
                               workers=ray_workers, address=cluster_address(address), version=version_number,
                               model=model)
    session = None
    if request.address:
        from orchestration.runtime import start_ray

        session = start_ray(request.address, None)
    try:
        result = run(request, log=ctx.say)
    finally:
        _stop_ray(session)
    ctx.say(f"checkpoint: {result['out']}")
    click.echo(json.dumps(result["metrics"], indent=2, default=str))


@cli.command("train-gen")
@root_option
@click.option("--rounds", default=None, metavar="K1,K2,...", help="Rounds to train from (default: all).")
@click.option("--preset", type=click.Choice(["tiny", "cpu", "paper"]), default="cpu", show_default=True,
              help="Network sizes: tiny (tests), cpu (this machine, about an hour), paper (Table 3).")
@click.option("--steps", type=click.IntRange(min=1), default=None, metavar="N",
              help="Diffusion steps (the hand VAE trains N/2, the object VAE N/4); default: the preset's.")
@click.option("--batch-size", type=click.IntRange(min=2), default=32, show_default=True)
@click.option("--validation-fraction", type=click.FloatRange(0.01, 0.9), default=0.2, show_default=True,
              help="Share of the objects held out of every stage (split by object, as train-disc splits).")
@click.option("--held-out", default=None, metavar="ID,ID,...", help="Hold out exactly these object ids instead.")
@click.option("--init-from", default=None, metavar="DIR", help="Warm-start from this generator checkpoint (same preset).")
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True,
              help="torch threads of a local run (more help only on an otherwise idle machine).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds the split, the batch order and the noise.")
@click.option("--out", default=None, metavar="DIR", help="Checkpoint folder (default: ROOT/checkpoints/gen/<preset>-<digest>).")
@click.option("--ray-workers", type=click.IntRange(min=1), default=1, show_default=True, help="Ray Train workers (with --address).")
@click.option("--version", "version_number", type=click.IntRange(min=1), default=None, metavar="N",
              help="Train on exactly the files of dataset version N (checked by sha256).")
@address_option
@click.pass_obj
def train_gen(ctx: CliContext, root: str, rounds: str | None, preset: str, steps: int | None, batch_size: int,
              validation_fraction: float, held_out: str | None, init_from: str | None, threads: int, seed: int, out: str | None,
              ray_workers: int, version_number: int | None, address: str | None) -> None:
    """Train the UGG generator (hand VAE, object VAE, diffusion) from ROOT's successful rows.

    Each stage resumes after a kill; a finished run returns at once. The result
    is a checkpoint folder for `label --generator ugg:DIR`. Locally it runs plain
    torch on the CPU; with --address (or RAY_ADDRESS) each stage runs on Ray
    Train's TorchTrainer with the same training function.
    """
    import json

    from pipeline.inputs import check_root

    check_root(root, must_exist=True)
    from orchestration.runtime import cluster_address
    from orchestration.train_gen import GenTrainRequest
    from orchestration.train_gen import train_gen as run

    request = GenTrainRequest(root=root, rounds=_parse_rounds(rounds), preset=preset, steps=steps, out=out, seed=seed,
                              validation_fraction=validation_fraction,
                              held_out=tuple(part for part in (held_out or "").split(",") if part),
                              init_from=init_from, batch_size=batch_size, threads=threads, workers=ray_workers,
                              address=cluster_address(address), version=version_number)
    session = None
    if request.address:
        from orchestration.runtime import start_ray

        session = start_ray(request.address, None)
    try:
        with _Progress("train-gen", ctx.quiet) as bar:
            result = run(request, log=ctx.say, progress=lambda stage, step, total: bar.update(step, total))
    finally:
        _stop_ray(session)
    ctx.say(f"checkpoint: {result['out']}")
    click.echo(json.dumps(result["metrics"], indent=2, default=str))


@cli.command()
@click.option("--mode", type=click.Choice(["grasp", "object", "joint"]), default="grasp", show_default=True)
@click.option("--generator", "generator_spec", default="ugg", show_default=True, metavar="ugg[:DIR][,KEY=VALUE...]")
@click.option("--root", default=None, metavar="ROOT",
              help="grasp mode: take the objects from ROOT's catalogue; object mode: hands from its successful rows.")
@click.option("--objects", "objects_spec", default=None, metavar="SOURCE", help="grasp mode: these objects (builtin[:N], a mesh file or folder).")
@click.option("--scales", default="0.1", show_default=True, metavar="S1,S2,...", help="grasp mode: object scales in metres.")
@click.option("--count", type=click.IntRange(min=1), default=16, show_default=True,
              help="Samples per (object, scale) in grasp mode, in all otherwise.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", required=True, metavar="DIR", help="Folder for grasps.parquet, points/*.ply and generate.json.")
@click.pass_obj
def generate(ctx: CliContext, mode: str, generator_spec: str, root: str | None, objects_spec: str | None, scales: str,
             count: int, seed: int, out: str) -> None:
    """Sample a UGG generator in grasp, object or joint mode and write the results for inspection."""
    from pipeline.inputs import check_generator, check_objects, check_root

    if root is not None:
        check_root(root, must_exist=True)
    if objects_spec is not None:
        check_objects(objects_spec, "--objects")
    check_generator(generator_spec)
    from orchestration.generate import generate as run

    summary = run(mode, generator_spec, out, root=root, objects=objects_spec, scales=_parse_scales(scales), count=count,
                  seed=seed, log=ctx.say)
    ctx.say(f"wrote {summary['rows']} rows to {out}")


@cli.group()
def dataset() -> None:
    """Inspect a dataset root: rounds, rows, success rates, objects, errors."""


@dataset.command("info")
@root_option
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a table.")
@click.option("--version", "version_number", type=click.IntRange(min=1), default=None, metavar="N",
              help="Read exactly the files of dataset version N (checked by sha256).")
def dataset_info(root: str, as_json: bool, version_number: int | None) -> None:
    """Rounds, rows, success rates, objects, errors and versions of ROOT (read through the dataset reader)."""
    import json

    from pipeline.inputs import check_root

    check_root(root, must_exist=True)
    from workers.dataset import Dataset

    reader = Dataset.open(root, version=version_number)
    info = reader.info() | {"versions": reader.versions_info()}
    if as_json:
        click.echo(json.dumps(info, indent=2))
        return
    from rich.table import Table

    table = Table(title=f"{info['rows']} rows in {len(info['rounds'])} rounds; {info['objects']} objects "
                        f"({info['catalogue_rows']} catalogue rows, {info['catalogue_errors']} quarantined meshes)")
    for column in ("round", "status", "generator", "backend", "parts", "shards", "rows", "objects", "success", "all six", "errors"):
        table.add_column(column)
    for r in info["rounds"]:
        pct = lambda v: "-" if v is None else f"{100 * v:.1f} %"  # noqa: E731
        table.add_row(str(r["round"]), r["status"], r["generator"], r["backend"], str(r["parts"]), str(r["shards"]),
                      str(r["rows"]), str(r["objects"]), pct(r["success_rate"]), pct(r["success_all6_rate"]), str(r["errors"]))
    console = _table_console()
    console.print(table)
    if info["versions"]:
        pinned = f" (this table: version {info['version']})" if info["version"] else ""
        versions = Table(title=f"{len(info['versions'])} dataset versions{pinned}")
        for column in ("version", "parent", "created", "rows", "shards", "catalogue parts", "changed"):
            versions.add_column(column)
        for v in info["versions"]:
            versions.add_row(str(v["version"]), str(v["parent"] or "-"), v["created_at"], str(v["rows"]), str(v["shards"]),
                             str(v["catalogue_parts"]), _describe_change(v["changed"]))
        console.print(versions)


def _describe_change(changed: dict) -> str:
    if "compacted" in changed:
        return f"compacted {changed['compacted']['shards_in']} shards into {changed['compacted']['shards_out']}"
    if "note" in changed:
        return changed["note"]
    return (f"round {changed.get('round')}: +{len(changed.get('new_objects', []))} objects, "
            f"{len(changed.get('changed_objects', []))} changed, +{changed.get('new_candidates', 0)} candidates, "
            f"{len(changed.get('quarantined', []))} quarantined")


@dataset.command("compact")
@root_option
@click.option("--target-rows", type=click.IntRange(min=1), default=100_000, show_default=True, metavar="N",
              help="Rows per compacted shard (the last one of a round may hold fewer).")
@click.option("--prune", is_flag=True,
              help="Also delete the shards compacted shards stand for: versions that list them can no longer be read.")
@click.pass_obj
def dataset_compact(ctx: CliContext, root: str, target_rows: int, prune: bool) -> None:
    """Merge the small shards of finished rounds into shards of about N rows, as a new dataset version.

    No row changes; readers pinned to older versions keep working until --prune.
    Holds the root's refresh lease (exit 75 while a refresh runs).
    """
    import os

    from orchestration.compact import compact

    if "://" not in root and not os.path.isdir(root):
        raise click.BadParameter(f"{root} is not a folder", param_hint="--root")
    report = compact(root, target_rows=target_rows, prune=prune)
    ctx.say(report.line())


@cli.command()
@root_option
@click.option("--objects", "objects_spec", required=True, metavar="SOURCE",
              help="The meshes the dataset should cover: builtin[:N], a mesh file or folder, or dexgraspnet:DIR.")
@click.option("--generator", default="seed", show_default=True, metavar="GEN", help="seed[:KEY=VALUE,...].")
@click.option("--candidates-per-object", type=click.IntRange(min=1), default=4, show_default=True,
              help="Candidates every (object, scale) should have under the current generator, backend and protocol.")
@click.option("--scales", default="0.08,0.1", show_default=True, metavar="S1,S2,...", help="Object scales in metres.")
@click.option("--backend", type=click.Choice(["sapien", "pybullet"]), default="sapien", show_default=True)
@click.option("--protocol", default=None, metavar="ID", help="Trial protocol id (default: the current one).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--round", "round_index", type=click.IntRange(min=0), default=None,
              help="Label into this round (default: the newest round made from the current inputs, else a new one).")
@click.option("--shards", type=click.IntRange(min=1), default=8, show_default=True, help="Shards for what this run adds.")
@click.option("--relabel", is_flag=True,
              help="Relabel (object, scale) pairs labelled only under another protocol or an older backend version.")
@click.option("--disc", default=None, metavar="DIR|default", help="Score every new candidate with this discriminator.")
@click.option("--keep", type=click.IntRange(min=1), default=None, metavar="N",
              help="With --disc: simulate only the top N of each (object, scale)'s new candidates.")
@click.option("--retrain-disc-after", type=click.IntRange(min=1), default=None, metavar="N",
              help="Retrain the discriminator on every round once N new rows arrived since refresh last trained it.")
@workers_option
@address_option
@executor_option
@click.pass_obj
def refresh(
    ctx: CliContext,
    root: str,
    objects_spec: str,
    generator: str,
    candidates_per_object: int,
    scales: str,
    backend: str,
    protocol: str | None,
    seed: int,
    round_index: int | None,
    shards: int,
    relabel: bool,
    disc: str | None,
    keep: int | None,
    retrain_disc_after: int | None,
    workers: int | None,
    address: str | None,
    executor: str,
) -> None:
    """The nightly job: catalogue and label only what SOURCE has that ROOT lacks, then write a dataset version.

    Exit status: 0 done or nothing new (one line says which), 3 partial (some
    inputs quarantined, the rest labelled), 75 another refresh holds ROOT,
    2 bad input.
    """
    from pipeline.inputs import check_backend, check_generator, check_objects, check_protocol, check_root

    check_root(root, must_exist=False)
    check_objects(objects_spec, "--objects")
    check_generator(generator)
    check_protocol(check_backend(backend), protocol)
    if keep is not None and disc is None:
        raise click.BadParameter("needs --disc: candidates are ranked by a discriminator", param_hint="--keep")
    if disc is not None:
        from workers.scorers import describe_scorer

        describe_scorer(disc, keep)
    from orchestration.refresh import RefreshRequest
    from orchestration.refresh import refresh as run_refresh

    sessions = []

    def make_runner():
        runner, session = _runner(executor, address, workers, ctx)
        sessions.append(session)
        return runner

    request = RefreshRequest(root=root, objects=objects_spec, generator=generator,
                             candidates_per_object=candidates_per_object, scales=_parse_scales(scales),
                             backend=backend, protocol=protocol, seed=seed, round=round_index, shards=shards,
                             relabel=relabel, disc=disc, keep=keep, retrain_disc_after=retrain_disc_after)
    # Progress bars only once there is work, so that a night with nothing new prints one line.
    progress = _StageProgress(quiet=True)

    def on_event(kind: str, info: dict) -> None:
        nonlocal progress
        if progress._quiet and not ctx.quiet:
            progress = _StageProgress(quiet=False).__enter__()
        progress.event(kind, info)

    try:
        outcome = run_refresh(request, make_runner=make_runner, on_event=on_event)
    finally:
        progress.__exit__(None, None, None)
        for session in sessions:
            _stop_ray(session)
    click.echo(outcome.line(), err=True)
    if outcome.retrained_disc:
        ctx.say(f"retrained the discriminator: {outcome.retrained_disc}")
    for line in outcome.quarantined:
        ctx.say(f"warning: quarantined {line}")
    if outcome.exit_code:
        raise SystemExit(outcome.exit_code)


@cli.command()
@root_option
@click.option("--objects", "objects_spec", required=True, metavar="SOURCE",
              help="The loop's objects: builtin[:N], a mesh file or folder, or dexgraspnet:DIR.")
@click.option("--rounds", "rounds", type=click.IntRange(min=1), required=True, metavar="R",
              help="Rounds the loop should have run (a rerun with more continues).")
@click.option("--name", default="default", show_default=True,
              help="The loop's name: ROOT/loops/NAME/ holds its manifest, checkpoints and reports.")
@click.option("--preset", type=click.Choice(["tiny", "cpu", "paper"]), default="cpu", show_default=True,
              help="The generator's size (train-gen's --preset).")
@click.option("--generator", default="seed", show_default=True, metavar="GEN",
              help="Round 0's generator; each later round samples with the generator the loop trained last.")
@candidates_option
@click.option("--keep", type=click.IntRange(min=1), default=None, metavar="N",
              help="From round 1: simulate only the top N of each (object, scale)'s candidates, ranked by the "
                   "discriminator the loop trained last.")
@click.option("--held-out", "held_out", default=None, metavar="ID,ID,...",
              help="Objects (ids or names) that never train; they are labelled every round and reported apart.")
@click.option("--held-out-fraction", type=click.FloatRange(0.0, 0.9, min_open=True), default=None, metavar="F",
              help="Instead of --held-out: this seeded fraction of the loop's objects (split by a hash of the id).")
@click.option("--patience", type=click.IntRange(min=1), default=None, metavar="P",
              help="Stop early once the round's success has not risen for P rounds.")
@click.option("--gen-steps", type=click.IntRange(min=1), default=None, metavar="N",
              help="Diffusion steps of each train-gen (default: the preset's).")
@click.option("--gen-batch-size", type=click.IntRange(min=1), default=32, show_default=True,
              help="Batch size of each train-gen (it needs at least one batch of successful rows).")
@click.option("--disc-epochs", type=click.IntRange(min=1), default=20, show_default=True,
              help="Epochs of each train-disc.")
@click.option("--sampling", default="", metavar="KEY=VALUE,...",
              help="Sampling overrides for the trained generators, as in ugg:DIR,KEY=VALUE (e.g. steps=20,tta_steps=50).")
@scales_option
@backend_option
@protocol_option
@seed_option
@shards_option
@click.option("--force", is_flag=True, help="Start over a loop of this name that was made from other inputs.")
@workers_option
@address_option
@executor_option
@click.pass_obj
def loop(
    ctx: CliContext,
    root: str,
    objects_spec: str,
    rounds: int,
    name: str,
    preset: str,
    generator: str,
    candidates_per_object: int,
    keep: int | None,
    held_out: str | None,
    held_out_fraction: float | None,
    patience: int | None,
    gen_steps: int | None,
    gen_batch_size: int,
    disc_epochs: int,
    sampling: str,
    scales: str,
    backend: str,
    protocol: str | None,
    seed: int,
    shards: int,
    force: bool,
    workers: int | None,
    address: str | None,
    executor: str,
) -> None:
    """Generate, label, train the discriminator and the generator, round after round.

    Round 0 samples with --generator; round k > 0 with the generator trained
    after round k-1 (and, with --keep, ranked by that round's discriminator);
    both trainers warm-start from the previous round and learn from every row
    the loop has labelled. Every stage is recorded in ROOT/loops/NAME/_loop.json:
    a killed loop resumes at the stage it was in, a finished one does nothing.
    """
    import os

    from pipeline.inputs import bad

    parsed_scales = _check_labelling_inputs(root, objects_spec, generator, backend, protocol, scales)
    if held_out and held_out_fraction is not None:
        raise bad("--held-out", "give --held-out or --held-out-fraction, not both")
    tokens = tuple(t.strip() for t in (held_out or "").split(",") if t.strip())
    if keep is not None and keep > candidates_per_object:
        raise bad("--keep", f"{keep} is more than --candidates-per-object {candidates_per_object}")
    from orchestration.loop import LoopRequest, check_held_out, check_loop_name, run_loop
    from orchestration.runtime import cluster_address

    for option, check in (("--name", lambda: check_loop_name(name)), ("--held-out", lambda: check_held_out(objects_spec, tokens))):
        try:
            check()
        except ValueError as exc:
            raise bad(option, str(exc)) from None
    request = LoopRequest(
        root=root, objects=objects_spec, rounds=rounds, name=name, preset=preset, generator=generator,
        candidates_per_object=candidates_per_object, keep=keep, held_out=tokens, held_out_fraction=held_out_fraction,
        patience=patience, scales=parsed_scales, backend=backend, protocol=protocol, seed=seed, shards=shards,
        gen_steps=gen_steps, gen_batch_size=gen_batch_size, disc_epochs=disc_epochs, sampling=sampling, force=force,
        address=cluster_address(address),
    )
    if sampling:  # imports torch, so after the cheap checks
        from orchestration.loop import check_sampling

        try:
            check_sampling(sampling)
        except ValueError as exc:
            raise bad("--sampling", str(exc)) from None
    if "://" in root or os.path.isdir(root):
        from schemas.layout import LOOP_LEASE
        from workers.lease import Lease
        from workers.storage import Root

        Lease(Root.open(root), LOOP_LEASE.format(name=name), what=f"loop {name}").check_free()  # before Ray starts
    runner, session = _runner(executor, address, workers, ctx, announce=False)
    try:
        with _StageProgress(ctx.quiet) as progress:
            outcome = run_loop(request, runner=runner, log=ctx.say, on_event=progress.event)
    finally:
        _stop_ray(session)
    click.echo(outcome.line, err=True)


@cli.command()
@root_option
@click.option("--grasp-id", required=True, metavar="ID", help="The grasp_id of a labelled row.")
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="The .mcap file to write.")
@click.option("--backend", default=None, help="Re-run in this backend (default: the one that labelled the row).")
@click.option("--direction", type=click.Choice(["+x", "-x", "+y", "-y", "+z", "-z"]), default=None,
              help="Gravity direction (default: the first one the grasp did not hold, else -z).")
@click.pass_obj
def replay(ctx: CliContext, root: str, grasp_id: str, out: str, backend: str | None, direction: str | None) -> None:
    """Re-run one labelled grasp and write it as MCAP, to watch in Foxglove."""
    from pipeline.inputs import check_backend, check_root

    check_root(root, must_exist=True)
    if backend is not None:
        check_backend(backend)
    from pipeline.replay import replay_grasp

    try:
        recording = replay_grasp(root, grasp_id, out, backend=backend, direction=direction)
    except KeyError as exc:
        raise click.ClickException(str(exc.args[0])) from None
    ctx.say(
        f"wrote {recording.path}: direction {recording.direction}, {recording.steps} steps, "
        f"{'held' if recording.held else 'not held'} (displacement {1000 * recording.displacement_m:.1f} mm)"
    )


@cli.command()
@root_option
@click.option("--round", "round_index", type=click.IntRange(min=0), required=True, metavar="K", help="The labelled round.")
@click.option("--out", default=None, type=click.Path(dir_okay=False), metavar="FILE",
              help="The HTML file to write (default: ROOT/reports/round-KKKK.html).")
@click.option("--held-out", "held_out", multiple=True, metavar="OBJECT",
              help="An object id (or catalogued name) held out of training; repeat for more. Listed and marked in the page.")
@click.option("--disc", "disc_dir", default=None, type=click.Path(file_okay=False, exists=True), metavar="DIR",
              help="A discriminator checkpoint folder: its metrics, Fig. 8 curves and held-out objects join the page.")
@click.option("--objects-shown", type=click.IntRange(min=0), default=6, show_default=True,
              help="Objects with interactive 3D grasp views (each view is one WebGL canvas in the page).")
@click.option("--grasps-per-object", type=click.IntRange(min=1), default=3, show_default=True)
@click.pass_obj
def report(ctx: CliContext, root: str, round_index: int, out: str | None, held_out: tuple[str, ...],
           disc_dir: str | None, objects_shown: int, grasps_per_object: int) -> None:
    """Write round K's report for people: one HTML page that opens with no network.

    The page holds the round's numbers (rows, success, success_all6, penetration), success per
    scale and per object, the held-out objects, and interactive 3D views of sample grasps (object
    mesh and hand, green where the grasp succeeded, red where it failed).
    """
    from pipeline.inputs import check_root

    check_root(root, must_exist=True)
    from orchestration.report_html import render_round_report
    from schemas.layout import REPORT_HTML
    from workers.storage import Root

    if out is None:
        where = Root.open(root)
        if not where.is_local:
            raise click.BadParameter("ROOT is not a local folder: give the file to write", param_hint="--out")
        out = where.path(REPORT_HTML.format(round=round_index))
    path = render_round_report(root, round_index, out, held_out_objects=held_out, disc_dir=disc_dir,
                               max_objects=objects_shown, grasps_per_object=grasps_per_object)
    ctx.say(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")


class _StageProgress:
    """One progress bar per stage of a round, on stderr when it is a terminal (gone when done);
    retries are reported either way, unless --quiet."""

    def __init__(self, quiet: bool):
        self._quiet = quiet
        self._progress = None
        self._tasks: dict[str, object] = {}

    def __enter__(self) -> _StageProgress:
        if not self._quiet and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(
                TextColumn("[bold]{task.description:<18}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                console=Console(stderr=True), transient=True,
            )
            self._progress.__enter__()
        return self

    def _bar(self, name: str, total: int | None):
        if name not in self._tasks:
            self._tasks[name] = self._progress.add_task(name, total=total)
        return self._tasks[name]

    def event(self, kind: str, info: dict) -> None:
        if kind == "retry" and not self._quiet:
            message = f"retry shard {info['shard']} (attempt {info['attempt']}): {info['reason']}"
            if self._progress is None:
                click.echo(message, err=True)
            else:
                self._progress.console.print(message)
        if self._progress is None:
            return
        if kind == "prepare":
            self._progress.update(self._bar("prepare-decompose", info["total"]), completed=info["done"], total=info["total"])
        elif kind == "plan":
            name = "sample+simulate"
            self._progress.update(self._bar(name, info["total"]), completed=info["skipped"], total=info["total"])
        elif kind == "written":
            self._progress.advance(self._bar("sample+simulate", None))

    def __exit__(self, *exc) -> None:
        if self._progress is not None:
            self._progress.__exit__(*exc)


def _print_summary(summary, root: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"round {summary.round}: {summary.status}", show_header=False)
    for key, value in summary.table():
        table.add_row(key, value)
    console = Console(stderr=True)
    console.print(table)
    for line in summary.quarantined:
        console.print(f"warning: quarantined {line}")


def main(argv: list[str] | None = None) -> None:
    """Entry point: one-line errors for users (``error: …``), tracebacks with --debug."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    if not debug:
        _quiet_third_party_warnings()
    try:
        cli.main(args=args, prog_name="ugg-pipeline", standalone_mode=False)
    except click.exceptions.Exit as exc:
        raise SystemExit(exc.exit_code) from None
    except click.ClickException as exc:
        hint = " (see --help)" if isinstance(exc, click.UsageError) else ""
        click.echo(f"error: {exc.format_message()}{hint}", err=True)
        raise SystemExit(EXIT_BAD_INPUT) from None
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        raise SystemExit(130) from None
    except Exception as exc:
        if debug:
            raise
        code = _exit_code(exc)
        text = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        suffix = "" if code != 1 else " (run with --debug for the traceback)"
        click.echo(f"error: {type(exc).__name__ + ': ' if code == 1 else ''}{text}{suffix}", err=True)
        raise SystemExit(code) from None


#: The project's own packages: their warnings are for the user; those of dependencies are not.
_OWN_MODULES = r"(ugg|workers|orchestration|pipeline|schemas)(\.|$)"


def _quiet_third_party_warnings() -> None:
    """Keep dependencies' warnings (deprecations, SAPIEN's "Failed to find system libvulkan" where no
    renderer is used) out of the terminal; ``--debug`` shows them. The project's own warnings stay."""
    import warnings

    warnings.simplefilter("ignore")
    warnings.filterwarnings("default", module=_OWN_MODULES)


def _exit_code(exc: Exception) -> int:
    """2 for bad input, 75 when another process holds the lease, 1 for anything unexpected."""
    from workers.lease import LeaseHeld

    if isinstance(exc, LeaseHeld):
        return EXIT_LOCKED
    if isinstance(exc, (ValueError, KeyError, FileNotFoundError, NotADirectoryError, PermissionError)):
        return EXIT_BAD_INPUT
    return 1


if __name__ == "__main__":
    main()
