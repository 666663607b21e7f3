"""The commands that train and sample the models: ``train-disc``, ``train-gen`` and ``generate``."""

from __future__ import annotations

import click

from pipeline.cli.common import (
    CliContext,
    Progress,
    address_option,
    apply,
    hand_option,
    objects_option,
    parse_rounds,
    parse_scales,
    ray_session,
    root_option,
    scales_option,
    seed_option,
    split_ids,
)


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


def _print_result(ctx: CliContext, result: dict) -> None:
    import json

    from workers.storage import public_uri

    ctx.say(f"checkpoint: {public_uri(result['out'])}")
    click.echo(json.dumps(result["metrics"], indent=2, default=str))


#: What both trainers take: where the rows come from, how they are split, where the checkpoint goes.
trainer_options = apply(
    root_option,
    click.option("--rounds", default=None, metavar="K1,K2,...", help="Rounds to train from (default: all)."),
    click.option("--validation-fraction", type=click.FloatRange(0.01, 0.9), default=0.2, show_default=True,
                 help="Share of the objects held out (split by object, never by row)."),
    click.option("--ray-workers", type=click.IntRange(min=1), default=1, show_default=True,
                 help="Ray Train workers (with --address)."),
    click.option("--version", "version_number", type=click.IntRange(min=1), default=None, metavar="N",
                 help="Train on exactly the files of dataset version N (checked by sha256)."),
    address_option,
)


def _check_root(root: str) -> None:
    from pipeline.inputs import check_root

    check_root(root, must_exist=True)


@click.command("train-disc")
@trainer_options
@click.option("--label", "label_column", type=click.Choice(["success", "success_all6"]), default="success", show_default=True)
@click.option("--epochs", type=click.IntRange(min=1), default=20, show_default=True)
@click.option("--batch-size", type=click.IntRange(min=2), default=64, show_default=True)
@seed_option("Seeds the split and the batch order.")
@click.option("--out", default=None, metavar="DIR", help="Checkpoint folder (default: ROOT/checkpoints/disc/<label>-<data digest>).")
@click.option("--model", "model_json", default=None, metavar="JSON",
              help='Model config fields in place of the defaults, e.g. \'{"hand_geometry": "pose"}\'.')
@click.option("--init-from", default=None, metavar="DIR",
              help="Warm-start from this discriminator checkpoint folder (a local folder or a store URI; its weights "
                   "hash is checked) of the same model sizes; ignored when resuming.")
@hand_option("The registered hand whose rounds the discriminator learns from (every round of it, or --rounds, "
             "all of it); the checkpoint records it.")
@click.pass_obj
def train_disc(ctx: CliContext, root: str, rounds: str | None, label_column: str, epochs: int, batch_size: int,
               validation_fraction: float, seed: int, out: str | None, ray_workers: int, version_number: int | None,
               model_json: str | None, init_from: str | None, hand: str, address: str | None) -> None:
    """Train the physics discriminator from ROOT's labelled shards (resumes after a kill).

    Locally it runs plain torch on the CPU; with --address (or RAY_ADDRESS) the same
    training function runs on Ray Train's TorchTrainer.
    """
    _check_root(root)
    from orchestration.runtime import cluster_address
    from orchestration.train_disc import DiscTrainRequest
    from orchestration.train_disc import train_disc as run

    model = _parse_model_json(model_json)
    request = DiscTrainRequest(root=root, rounds=parse_rounds(rounds), label=label_column, epochs=epochs, out=out,
                               seed=seed, validation_fraction=validation_fraction, batch_size=batch_size,
                               workers=ray_workers, address=cluster_address(address), version=version_number,
                               model=model, init_from=init_from, hand=hand)
    with ray_session(request.address):
        result = run(request, log=ctx.say)
    _print_result(ctx, result)


@click.command("train-gen")
@trainer_options
@click.option("--preset", type=click.Choice(["tiny", "tiny-v2", "cpu", "cpu-v2", "paper"]), default="cpu", show_default=True,
              help="Network sizes and design: tiny (tests), cpu (this machine, about an hour), paper (Table 3); "
                   "the -v2 presets are grasp-first (joints, keypoint tokens, per-dimension statistics).")
@click.option("--steps", type=click.IntRange(min=1), default=None, metavar="N",
              help="Diffusion steps (the hand VAE trains N/2, the object VAE N/4); default: the preset's.")
@click.option("--batch-size", type=click.IntRange(min=2), default=32, show_default=True)
@click.option("--held-out", default=None, metavar="ID,ID,...", help="Hold out exactly these objects instead (ids or catalogue names).")
@click.option("--init-from", default=None, metavar="DIR",
              help="Warm-start from this generator checkpoint (same preset); its VAEs and latent statistics are kept.")
@click.option("--retrain-vaes", is_flag=True, help="With --init-from: train the VAEs again and measure new latent statistics.")
@click.option("--grasp-fraction", type=click.FloatRange(0.0, 1.0), default=None, metavar="F",
              help="Share of diffusion steps at grasp mode's condition (default: 0.75 for the -v2 presets, else 0).")
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True,
              help="torch threads of a local run (more help only on an otherwise idle machine).")
@seed_option("Seeds the split, the batch order and the noise.")
@click.option("--out", default=None, metavar="DIR", help="Checkpoint folder (default: ROOT/checkpoints/gen/<preset>-<digest>).")
@hand_option("The registered hand whose rounds the generator learns from (every round of it, or --rounds, all of "
             "it); the preset is sized for it and the checkpoint records it.")
@click.pass_obj
def train_gen(ctx: CliContext, root: str, rounds: str | None, preset: str, steps: int | None, batch_size: int,
              validation_fraction: float, held_out: str | None, init_from: str | None, retrain_vaes: bool,
              grasp_fraction: float | None, threads: int, seed: int, out: str | None,
              ray_workers: int, version_number: int | None, address: str | None, hand: str) -> None:
    """Train the UGG generator (hand VAE, object VAE, diffusion) from ROOT's successful rows.

    Each part resumes after a kill; a finished run returns at once. The result
    is a checkpoint folder for `label --generator ugg:DIR`. Locally it runs plain
    torch on the CPU; with --address (or RAY_ADDRESS) each part runs on Ray
    Train's TorchTrainer with the same training function.
    """
    _check_root(root)
    from orchestration.runtime import cluster_address
    from orchestration.train_gen import GenTrainRequest
    from orchestration.train_gen import train_gen as run

    request = GenTrainRequest(root=root, rounds=parse_rounds(rounds), preset=preset, steps=steps, out=out, seed=seed,
                              validation_fraction=validation_fraction, held_out=split_ids(held_out),
                              init_from=init_from, batch_size=batch_size, threads=threads, workers=ray_workers,
                              address=cluster_address(address), version=version_number,
                              grasp_fraction=grasp_fraction, retrain_vaes=retrain_vaes, hand=hand)
    with ray_session(request.address), Progress(ctx.quiet) as progress:
        result = run(request, log=ctx.say, progress=progress.update)
    _print_result(ctx, result)


@click.command()
@click.option("--mode", type=click.Choice(["grasp", "object", "joint"]), default="grasp", show_default=True)
@click.option("--generator", "generator_spec", default="ugg", show_default=True, metavar="ugg[:DIR][,KEY=VALUE...]")
@click.option("--root", default=None, metavar="ROOT",
              help="grasp mode: take the objects from ROOT's catalogue; object mode: hands from its successful rows.")
@objects_option(default=None, help="grasp mode: these objects (builtin[:N], a mesh file or folder).")
@scales_option(default="0.1", help="grasp mode: object scales in metres.")
@click.option("--count", type=click.IntRange(min=1), default=16, show_default=True,
              help="Samples per (object, scale) in grasp mode, in all otherwise.")
@seed_option()
@click.option("--out", required=True, metavar="DIR", help="Folder for grasps.parquet, points/*.ply and generate.json.")
@hand_option("The registered hand the generator's grasps are for (a checkpoint of another hand is refused).")
@click.pass_obj
def generate(ctx: CliContext, mode: str, generator_spec: str, root: str | None, objects_spec: str | None, scales: str,
             count: int, seed: int, out: str, hand: str) -> None:
    """Sample a UGG generator in grasp, object or joint mode and write the results for inspection."""
    from pipeline.inputs import check_generator, check_objects, check_root

    if root is not None:
        check_root(root, must_exist=True)
    if objects_spec is not None:
        check_objects(objects_spec, "--objects")
    check_generator(generator_spec, hand=hand)
    from orchestration.generate import generate as run

    summary = run(mode, generator_spec, out, root=root, objects=objects_spec, scales=parse_scales(scales), count=count,
                  seed=seed, log=ctx.say, hand=hand)
    ctx.say(f"wrote {summary['rows']} rows to {out}")
