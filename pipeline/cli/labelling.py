"""The commands that label: ``label``, ``eval``, ``refresh`` and ``loop``."""

from __future__ import annotations

from contextlib import contextmanager

import click

from pipeline.cli.common import (
    CliContext,
    Progress,
    apply,
    backend_option,
    candidates_option,
    check_disc,
    check_keep,
    check_labelling_inputs,
    check_leases_free,
    disc_option,
    execution_options,
    generator_option,
    hand_option,
    keep_option,
    make_runner,
    objects_option,
    protocol_option,
    root_option,
    running,
    scales_option,
    seed_option,
    shards_option,
    split_ids,
    stop_ray,
)

#: What fixes a labelled round's trials, shared by every command that labels.
trial_options = apply(backend_option(), protocol_option, seed_option())


@click.command()
@root_option
@objects_option(default="builtin:8", show_default=True)
@generator_option("seed[:KEY=VALUE,...], ugg[:DIR][,KEY=VALUE...] or dexgraspnet:DIR (replay recorded grasps).")
@shards_option()
@click.option("--round", "round_index", type=click.IntRange(min=0), default=0, show_default=True)
@candidates_option()
@scales_option()
@trial_options
@click.option("--force", is_flag=True, help="Replace a round that was made from other inputs.")
@disc_option("Score every candidate with this discriminator checkpoint (the disc_score column).")
@keep_option("With --disc: simulate only the top N of each (object, scale)'s candidates drawn by this run.")
@click.option("--max-in-flight", type=click.IntRange(min=1), default=None, metavar="N",
              help="Shards submitted at once (default: one per worker, so none waits behind another worker's; twice that where sampling has its own GPU workers); bounds the driver's and object store's memory.")
@click.option("--record-mcap", type=click.FloatRange(0.0, 1.0), default=0.0, show_default=True, metavar="FRACTION",
              help="Also write this fraction of the trials as MCAP under ROOT/mcap/ (Foxglove).")
@click.option("--verbose", "-v", is_flag=True,
              help="Also the executor line, and the summary table when there was nothing to do.")
@click.option("--json", "as_json", is_flag=True, help="Print the round's summary as one JSON object on stdout.")
@hand_option("The registered hand (ugg.hand.registry: shadow, leap, ...) whose grasps the round samples and labels; "
             "a round holds one hand.")
@execution_options
@click.pass_obj
def label(ctx: CliContext, root: str, objects_spec: str, generator: str, shards: int, round_index: int,
          candidates_per_object: int, scales: str, backend: str, protocol: str | None, seed: int, force: bool,
          disc: str | None, keep: int | None, max_in_flight: int | None, record_mcap: float, verbose: bool,
          as_json: bool, hand: str, workers: int | None, address: str | None, executor: str) -> None:
    """Sample candidates, label them in gravity trials and write Parquet shards.

    Safe to kill and rerun: completed shards are verified by sha256 and
    skipped; only missing or damaged shards are redone. A rerun that asks for
    more candidates, objects or scales labels only what is new.
    """
    parsed_scales = check_labelling_inputs(root, objects_spec, generator, backend, protocol, scales, hand)
    check_disc(disc, keep, hand=hand)
    from orchestration.rounds import RoundRequest, round_lease, run_round

    check_leases_free(root, lambda where: [round_lease(where, round_index)])
    config = RoundRequest(
        root=root, objects=objects_spec, generator=generator, shards=shards, round=round_index,
        candidates_per_object=candidates_per_object, scales=parsed_scales, backend=backend, protocol=protocol,
        seed=seed, force=force, record_mcap=record_mcap, disc=disc, keep=keep, hand=hand,
    )
    with _run(executor, address, workers, ctx, announce=verbose, max_in_flight=max_in_flight) as (runner, progress):
        summary = run_round(config, runner=runner, on_event=progress.event)
    if as_json:
        import json

        click.echo(json.dumps(summary.__dict__))
    if summary.nothing_to_do and not verbose:
        ctx.say(f"round {summary.round} already holds every requested candidate: nothing to do "
                f"({summary.rows} rows; --verbose for the summary, or reports/round-{summary.round:04d}.json)")
    elif not ctx.quiet:
        _print_summary(summary)
        if summary.nothing_to_do:
            ctx.say(f"round {summary.round} already holds every requested candidate: nothing to do")


@contextmanager
def _run(kind: str, address: str | None, workers: int | None, ctx: CliContext, **options):
    """The runner and the progress display of a labelling command, both closed after the block."""
    with running(kind, address, workers, ctx, **options) as runner, Progress(ctx.quiet) as progress:
        yield runner, progress


def _print_summary(summary) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"round {summary.round}: {summary.status}", show_header=False)
    for key, value in summary.table():
        table.add_row(key, value)
    console = Console(stderr=True)
    console.print(table)
    for line in summary.quarantined:
        console.print(f"warning: quarantined {line}")


@click.command("eval")
@root_option
@generator_option("seed[:KEY=VALUE,...], ugg[:DIR][,KEY=VALUE...] or dexgraspnet:DIR (a replay is scored like any generator).",
                  default=None, required=True)
@objects_option(required=True)
@disc_option("Score the candidates with this discriminator and add the 'disc' row: its top --keep of each (object, scale).")
@keep_option("With --disc: candidates the disc row keeps per (object, scale) (default: 3/4 of M, the paper's 30 of 40).")
@candidates_option(default=40, help="Candidates per object and scale.")
@scales_option()
@trial_options
@click.option("--name", default=None, metavar="NAME",
              help="The evaluation's folder ROOT/evals/NAME and report ROOT/reports/eval-NAME (default: generator id + digest).")
@shards_option(help="Shards per labelled round.")
@click.option("--json", "json_file", default=None, type=click.Path(dir_okay=False), metavar="FILE",
              help="Also write eval.json's content to FILE.")
@hand_option("The registered hand of the generator's grasps; the evaluation's rounds, Q1 and entropy are that hand's.")
@execution_options
@click.pass_obj
def eval_command(ctx: CliContext, root: str, generator: str, objects_spec: str, disc: str | None, keep: int | None,
                 candidates_per_object: int, scales: str, backend: str, protocol: str | None, seed: int, name: str | None,
                 shards: int, json_file: str | None, hand: str, workers: int | None, address: str | None,
                 executor: str) -> None:
    """The paper's Table 1 for GEN on SOURCE: success, success_all6, Q1, max penetration, joint-angle entropy,
    with the breakdown rows raw, + TTA and + discriminator top-n.

    Candidates are labelled in a dataset of the evaluation's own (ROOT/evals/NAME, never mixed with
    training rounds); a rerun labels nothing new. Writes ROOT/reports/eval-NAME/eval.{json,md,png}.
    """
    from pipeline.inputs import bad

    parsed_scales = check_labelling_inputs(root, objects_spec, generator, backend, protocol, scales, hand)
    check_disc(disc, keep, candidates_per_object, hand=hand)
    from orchestration.evaluate import (
        EvalRequest,
        check_name,
        eval_name,
        eval_root_uri,
        plan_rows,
        report_paths,
        run_eval,
    )
    from orchestration.rounds import round_lease

    if name is not None:
        try:
            check_name(name)
        except ValueError as exc:
            raise bad("--name", str(exc)) from None
    request = EvalRequest(root=root, generator=generator, objects=objects_spec, disc=disc, keep=keep,
                          candidates_per_object=candidates_per_object, scales=parsed_scales, backend=backend,
                          protocol=protocol, seed=seed, name=name, shards=shards, hand=hand)
    rows = plan_rows(request)
    evaluation = eval_name(request, rows)

    def leases(where):
        from workers.storage import Root

        eval_root = Root.open(eval_root_uri(where.uri, evaluation))
        return [round_lease(eval_root, row.round) for row in rows]

    check_leases_free(root, leases)
    with _run(executor, address, workers, ctx, announce=False) as (runner, progress):
        document = run_eval(request, runner=runner, on_event=progress.event, log=ctx.say)
    if json_file:
        import json
        from pathlib import Path

        from ugg.files import atomic_write_bytes

        atomic_write_bytes(Path(json_file), (json.dumps(document, indent=2) + "\n").encode())
    paths = report_paths(root, document["name"])
    if not ctx.quiet:
        from orchestration.evaluate import markdown_table

        click.echo(markdown_table(document), err=True)
    ctx.say(f"report: {paths['json']} (and eval.md, eval.png)")


@click.command()
@root_option
@objects_option(required=True, help="The meshes the dataset should cover: builtin[:N], a mesh file or folder, or dexgraspnet:DIR.")
@generator_option("seed[:KEY=VALUE,...].")
@candidates_option(help="Candidates every (object, scale) should have under the current generator, backend and protocol.")
@scales_option()
@trial_options
@click.option("--round", "round_index", type=click.IntRange(min=0), default=None,
              help="Label into this round (default: the newest round made from the current inputs, else a new one).")
@shards_option(help="Shards for what this run adds.")
@click.option("--relabel", is_flag=True,
              help="Relabel (object, scale) pairs labelled only under another protocol or an older backend version.")
@disc_option("Score every new candidate with this discriminator.")
@keep_option("With --disc: simulate only the top N of each (object, scale)'s new candidates.")
@click.option("--retrain-disc-after", type=click.IntRange(min=1), default=None, metavar="N",
              help="Retrain the discriminator on every round once N new rows arrived since refresh last trained it.")
@hand_option("The registered hand whose grasps refresh samples and labels (its rounds hold that hand).")
@execution_options
@click.pass_obj
def refresh(ctx: CliContext, root: str, objects_spec: str, generator: str, candidates_per_object: int, scales: str,
            backend: str, protocol: str | None, seed: int, round_index: int | None, shards: int, relabel: bool,
            disc: str | None, keep: int | None, retrain_disc_after: int | None, hand: str, workers: int | None,
            address: str | None, executor: str) -> None:
    """The nightly job: catalogue and label only what SOURCE has that ROOT lacks, then write a dataset version.

    Exit status: 0 done or nothing new (one line says which), 3 partial (some
    inputs quarantined, the rest labelled), 75 another refresh holds ROOT,
    2 bad input.
    """
    parsed_scales = check_labelling_inputs(root, objects_spec, generator, backend, protocol, scales, hand)
    check_disc(disc, keep, hand=hand)
    from orchestration.refresh import RefreshRequest
    from orchestration.refresh import refresh as run_refresh

    sessions = []

    def runner_when_needed():
        # Ray starts only once refresh finds work, so that a night with nothing new prints one line.
        runner, session = make_runner(executor, address, workers, ctx)
        sessions.append(session)
        return runner

    request = RefreshRequest(root=root, objects=objects_spec, generator=generator,
                             candidates_per_object=candidates_per_object, scales=parsed_scales,
                             backend=backend, protocol=protocol, seed=seed, round=round_index, shards=shards,
                             relabel=relabel, disc=disc, keep=keep, retrain_disc_after=retrain_disc_after, hand=hand)
    try:
        with Progress(ctx.quiet) as progress:
            outcome = run_refresh(request, make_runner=runner_when_needed, on_event=progress.event)
    finally:
        for session in sessions:
            stop_ray(session)
    click.echo(outcome.line(), err=True)
    if outcome.retrained_disc:
        ctx.say(f"retrained the discriminator: {outcome.retrained_disc}")
    for line in outcome.quarantined:
        ctx.say(f"warning: quarantined {line}")
    if outcome.exit_code:
        raise SystemExit(outcome.exit_code)


@click.command()
@root_option
@objects_option(required=True, help="The loop's objects: builtin[:N], a mesh file or folder, or dexgraspnet:DIR.")
@click.option("--rounds", "rounds", type=click.IntRange(min=1), required=True, metavar="R",
              help="Rounds the loop should have run (a rerun with more continues).")
@click.option("--name", default="default", show_default=True,
              help="The loop's name: ROOT/loops/NAME/ holds its manifest, checkpoints and reports.")
@click.option("--preset", type=click.Choice(["tiny", "cpu", "paper"]), default="cpu", show_default=True,
              help="The generator's size (train-gen's --preset).")
@generator_option("Round 0's generator; each later round samples with the generator the loop trained last.")
@candidates_option()
@keep_option("From round 1: simulate only the top N of each (object, scale)'s candidates, ranked by the "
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
@scales_option()
@trial_options
@shards_option()
@click.option("--force", is_flag=True, help="Start over a loop of this name that was made from other inputs.")
@hand_option("The registered hand of the loop: every round, discriminator and generator it makes is that hand's.")
@execution_options
@click.pass_obj
def loop(ctx: CliContext, root: str, objects_spec: str, rounds: int, name: str, preset: str, generator: str,
         candidates_per_object: int, keep: int | None, held_out: str | None, held_out_fraction: float | None,
         patience: int | None, gen_steps: int | None, gen_batch_size: int, disc_epochs: int, sampling: str,
         scales: str, backend: str, protocol: str | None, seed: int, shards: int, force: bool, hand: str,
         workers: int | None, address: str | None, executor: str) -> None:
    """Generate, label, train the discriminator and the generator, round after round.

    Round 0 samples with --generator; round k > 0 with the generator trained
    after round k-1 (and, with --keep, ranked by that round's discriminator);
    both trainers warm-start from the previous round and learn from every row
    the loop has labelled. Every step is recorded in ROOT/loops/NAME/_loop.json:
    a killed loop resumes at the step it was in, a finished one does nothing.
    """
    from pipeline.inputs import bad

    parsed_scales = check_labelling_inputs(root, objects_spec, generator, backend, protocol, scales, hand)
    if held_out and held_out_fraction is not None:
        raise bad("--held-out", "give --held-out or --held-out-fraction, not both")
    tokens = split_ids(held_out)
    check_keep(keep, candidates_per_object)  # the loop ranks by the discriminator it trains
    from orchestration.loop import LoopRequest, check_held_out, check_loop_name, check_sampling, loop_lease, run_loop
    from orchestration.runtime import cluster_address

    checks = [("--name", lambda: check_loop_name(name)), ("--held-out", lambda: check_held_out(objects_spec, tokens))]
    if sampling:  # imports torch, so after the cheap checks
        checks.append(("--sampling", lambda: check_sampling(sampling)))
    for option, check in checks:
        try:
            check()
        except ValueError as exc:
            raise bad(option, str(exc)) from None
    request = LoopRequest(
        root=root, objects=objects_spec, rounds=rounds, name=name, preset=preset, generator=generator,
        candidates_per_object=candidates_per_object, keep=keep, held_out=tokens, held_out_fraction=held_out_fraction,
        patience=patience, scales=parsed_scales, backend=backend, protocol=protocol, seed=seed, shards=shards,
        gen_steps=gen_steps, gen_batch_size=gen_batch_size, disc_epochs=disc_epochs, sampling=sampling, force=force,
        address=cluster_address(address), hand=hand,
    )
    check_leases_free(root, lambda where: [loop_lease(where, name)])
    with _run(executor, address, workers, ctx, announce=False) as (runner, progress):
        outcome = run_loop(request, runner=runner, log=ctx.say, on_event=progress.event)
    click.echo(outcome.line, err=True)
