"""The commands that build and read what lies under a root: ``objects``, ``dataset``, ``replay``,
``report`` and ``version``."""

from __future__ import annotations

from pathlib import Path

import click

from pipeline.cli.common import (
    EXIT_STRICT_ERRORS,
    CliContext,
    Progress,
    backend_option,
    execution_options,
    parse_scales,
    root_option,
    running,
    seed_option,
    table_console,
)


def _check_root(root: str, must_exist: bool = True) -> None:
    from pipeline.inputs import check_root

    check_root(root, must_exist=must_exist)


def _json_option(help: str):
    return click.option("--json", "as_json", is_flag=True, help=help)


@click.command()
def version() -> None:
    """Print the versions of this package, its schema and its engines."""
    from orchestration.package_versions import package_versions
    from schemas.version import SCHEMA_VERSION

    versions = package_versions()
    click.echo(f"ugg-pipeline {versions.pop('ugg-pipeline')} (schema {SCHEMA_VERSION})")
    for name, value in versions.items():
        click.echo(f"  {name} {value}")


@click.group()
def objects() -> None:
    """Build and inspect the object catalogue."""


@objects.command("add")
@click.argument("source")
@root_option
@click.option("--scales", default=None, metavar="S1,S2,...", help="Object scales in metres (default: 0.06,0.08,0.1,0.12,0.15).")
@seed_option("Base seed of the point clouds.")
@click.option("--coacd-timeout", type=click.FloatRange(min=0.1), default=None, help="Seconds CoACD may spend on one mesh before the convex-hull fallback.")
@click.option("--strict", is_flag=True, help="Exit non-zero when any mesh was quarantined.")
@execution_options
@click.pass_obj
def objects_add(ctx: CliContext, source: str, root: str, scales: str | None, seed: int, coacd_timeout: float | None,
                strict: bool, workers: int | None, address: str | None, executor: str) -> None:
    """Prepare and decompose the meshes of SOURCE into the catalogue.

    SOURCE is 'builtin[:N]' (meshes shipped with pybullet_data), a mesh file or
    folder (.obj .stl .ply .off .glb, recursive), or 'dexgraspnet:DIR'
    (DexGraspNet's meshdata/<code>/coacd/decomposed.obj, used as they are).
    Bad meshes are quarantined under ROOT/errors/objects/ and the rest go on.
    """
    from pipeline.inputs import check_objects

    _check_root(root, must_exist=False)
    check_objects(source, "SOURCE")
    parsed_scales = parse_scales(scales)

    import dataclasses

    from orchestration.catalogue import add_objects
    from workers.decompose import CoacdParams

    coacd_params = CoacdParams() if coacd_timeout is None else dataclasses.replace(CoacdParams(), timeout_s=coacd_timeout)
    with running(executor, address, workers, ctx) as runner, Progress(ctx.quiet) as progress:
        report = add_objects(root, source, runner=runner, scales=parsed_scales, point_base_seed=seed,
                             coacd_params=coacd_params, on_progress=progress.step("prepare-decompose"))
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
@_json_option("Print JSON lines instead of a table.")
def objects_list(root: str, as_json: bool) -> None:
    """List the catalogued objects, one line per object."""
    import json

    _check_root(root)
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
        table.add_row(e["object_id"], e["name"], ",".join(f"{s:g}" for s in e["scales"]), str(e["parts_count"]),
                      e["parts_method"], "yes" if e["watertight"] else "no", e["source"])
    table_console().print(table)


@click.group()
def dataset() -> None:
    """Inspect a dataset root: rounds, rows, success rates, objects, errors."""


@dataset.command("info")
@root_option
@_json_option("Print one JSON object instead of a table.")
@click.option("--version", "version_number", type=click.IntRange(min=1), default=None, metavar="N",
              help="Read exactly the files of dataset version N (checked by sha256).")
@click.option("--hand", default=None, metavar="HAND",
              help="Only the rounds of this registered hand (default: every hand, each round naming its hand and "
                   "the totals given per hand).")
def dataset_info(root: str, as_json: bool, version_number: int | None, hand: str | None) -> None:
    """Rounds, rows, success rates, objects, errors and versions of ROOT (read through the dataset reader)."""
    import json

    _check_root(root)
    if hand is not None:
        from pipeline.inputs import bad
        from ugg.hand.registry import check_hand_id

        try:
            check_hand_id(hand)
        except KeyError as exc:
            raise bad("--hand", str(exc.args[0])) from None
    from workers.dataset import Dataset

    reader = Dataset.open(root, version=version_number)
    info = reader.info(hand=hand) | {"versions": reader.versions_info()}
    if as_json:
        click.echo(json.dumps(info, indent=2))
        return
    from rich.table import Table

    table = Table(title=f"{info['rows']} rows in {len(info['rounds'])} rounds; {info['objects']} objects "
                        f"({info['catalogue_rows']} catalogue rows, {info['catalogue_errors']} quarantined meshes)")
    for column in ("round", "hand", "status", "generator", "backend", "parts", "shards", "rows", "objects", "success",
                   "all six", "errors"):
        table.add_column(column)
    pct = lambda v: "-" if v is None else f"{100 * v:.1f} %"  # noqa: E731
    for r in info["rounds"]:
        table.add_row(str(r["round"]), r["hand"], r["status"], r["generator"], r["backend"], str(r["parts"]),
                      str(r["shards"]), str(r["rows"]), str(r["objects"]), pct(r["success_rate"]),
                      pct(r["success_all6_rate"]), str(r["errors"]))
    console = table_console()
    console.print(table)
    if len(info["hands"]) > 1:
        hands = Table(title="per hand")
        for column in ("hand", "rounds", "rows", "success", "all six"):
            hands.add_column(column)
        for name, h in info["hands"].items():
            hands.add_row(name, str(len(h["rounds"])), str(h["rows"]), pct(h["success_rate"]), pct(h["success_all6_rate"]))
        console.print(hands)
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


@click.command()
@root_option
@click.option("--grasp-id", required=True, metavar="ID", help="The grasp_id of a labelled row.")
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="The .mcap file to write.")
@backend_option(default=None, help="Re-run in this backend (default: the one that labelled the row).")
@click.option("--direction", type=click.Choice(["+x", "-x", "+y", "-y", "+z", "-z"]), default=None,
              help="Gravity direction (default: the first one the grasp did not hold, else -z).")
@click.pass_obj
def replay(ctx: CliContext, root: str, grasp_id: str, out: str, backend: str | None, direction: str | None) -> None:
    """Re-run one labelled grasp and write it as MCAP, to watch in Foxglove."""
    _check_root(root)
    from pipeline.replay import replay_grasp

    try:
        recording = replay_grasp(root, grasp_id, out, backend=backend, direction=direction)
    except KeyError as exc:
        raise click.ClickException(str(exc.args[0])) from None
    ctx.say(
        f"wrote {recording.path}: direction {recording.direction}, {recording.steps} steps, "
        f"{'held' if recording.held else 'not held'} (displacement {1000 * recording.displacement_m:.1f} mm)"
    )


@click.command()
@root_option
@click.option("--round", "round_index", type=click.IntRange(min=0), required=True, metavar="K", help="The labelled round.")
@click.option("--out", default=None, metavar="FILE",
              help="The HTML file to write, a local path or a store URI (default: ROOT/reports/round-KKKK.html).")
@click.option("--held-out", "held_out", multiple=True, metavar="OBJECT",
              help="An object id (or catalogued name) held out of training; repeat for more. Listed and marked in the page.")
@click.option("--disc", "disc_dir", default=None, metavar="DIR",
              help="A discriminator checkpoint folder (a local folder or a store URI): its metrics, Fig. 8 curves "
                   "and held-out objects join the page.")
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
    _check_root(root)
    from orchestration.report_html import render_round_report
    from schemas.layout import REPORT_HTML
    from workers.storage import Root, is_uri, public_uri, split_location

    if disc_dir is not None and not is_uri(disc_dir) and not Path(disc_dir).expanduser().is_dir():
        raise click.BadParameter(f"{disc_dir}: no such folder", param_hint="--disc")
    if out is None:
        out = Root.open(root).uri_of(REPORT_HTML.format(round=round_index))
    path = render_round_report(root, round_index, out, held_out_objects=held_out, disc_dir=disc_dir,
                               max_objects=objects_shown, grasps_per_object=grasps_per_object)
    folder, name = split_location(path)
    ctx.say(f"wrote {public_uri(path)} ({(Root.open(folder).size(name) or 0) / 1e6:.1f} MB)")
