"""The ``ugg-pipeline`` command line: the group, its entry point and the exit statuses.

The commands live by group, in :mod:`pipeline.cli.labelling` (label, eval, refresh, loop),
:mod:`pipeline.cli.training` (train-disc, train-gen, generate) and :mod:`pipeline.cli.data`
(objects, dataset, replay, report, version); what they share is :mod:`pipeline.cli.common`.
Heavy packages (torch, ray, sapien, pybullet, coacd, trimesh, pyarrow, plotly) are imported
inside the commands, so ``ugg-pipeline --help`` starts instantly.
"""

from __future__ import annotations

import sys

import click

from pipeline.cli import data, labelling, training
from pipeline.cli.common import EXIT_BAD_INPUT, EXIT_LOCKED, EXIT_STRICT_ERRORS, CliContext

__all__ = ["EXIT_BAD_INPUT", "EXIT_LOCKED", "EXIT_STRICT_ERRORS", "cli", "main"]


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


for _command in (data.version, data.objects, labelling.label, labelling.eval_command, training.train_disc,
                 training.train_gen, training.generate, labelling.loop, data.replay, data.report, data.dataset,
                 labelling.refresh):
    cli.add_command(_command)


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
        if code == 1:
            click.echo(f"error: internal error: {type(exc).__name__}: {text} (run with --debug for the traceback)", err=True)
        else:
            click.echo(f"error: {text}", err=True)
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
    """2 for bad input (``ugg.errors.BadInput``, a path that is not there or not readable), 75 when
    another process holds the lease, 1 for anything else: an internal error, a dependency's
    ``ValueError`` or ``KeyError`` and a damaged file under ROOT (``SchemaError``, ``ManifestError``)
    included."""
    from ugg.errors import BadInput
    from workers.lease import LeaseHeld

    if isinstance(exc, LeaseHeld):
        return EXIT_LOCKED
    if isinstance(exc, (BadInput, FileNotFoundError, NotADirectoryError, PermissionError)):
        return EXIT_BAD_INPUT
    return 1
