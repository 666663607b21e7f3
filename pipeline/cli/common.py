"""What the commands share: the context, the options several commands take, the checks they run
before anything heavy, the executor, and the one progress display.

Only ``click`` is imported here; everything heavy is imported inside the function that needs it,
so ``ugg-pipeline --help`` starts instantly.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable
from contextlib import contextmanager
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


class RegistryChoice(click.Choice):
    """A choice whose values a registry lists, read when first needed (``--help``, validation), so the
    registry is the one list and building the command line imports nothing."""

    def __init__(self, load: Callable[[], Iterable[str]]):
        self._load = load
        self.case_sensitive = True

    @property
    def choices(self) -> tuple[str, ...]:  # type: ignore[override]
        return tuple(self._load())


def _backend_names() -> tuple[str, ...]:
    from workers.trials.registry import backend_names

    return backend_names()


def _hand_ids() -> tuple[str, ...]:
    from ugg.hand.registry import hand_ids

    return hand_ids()


def hand_option(help: str = "The registered hand (ugg.hand.registry) whose grasps the command makes or reads; "
                            "a round, a loop and a model hold one hand each."):
    return click.option("--hand", type=RegistryChoice(_hand_ids), default="shadow", show_default=True, help=help)


# --- options ------------------------------------------------------------------------------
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


def objects_option(help: str = "builtin[:N], a mesh file or folder, or dexgraspnet:DIR.", **kwargs):
    return click.option("--objects", "objects_spec", metavar="SOURCE", help=help, **kwargs)


def generator_option(help: str, default: str | None = "seed", **kwargs):
    if default is not None:  # click 8.5 counts an explicit default=None as given, so required would never fire
        kwargs.update(default=default, show_default=True)
    return click.option("--generator", metavar="GEN", help=help, **kwargs)


def shards_option(help: str = "Shards for the candidates this run adds (units of work and retry)."):
    return click.option("--shards", type=click.IntRange(min=1), default=8, show_default=True, help=help)


def candidates_option(default: int = 4, help: str = "Candidates per object and scale the round should hold "
                                                     "(raising it adds only the new ones)."):
    return click.option("--candidates-per-object", type=click.IntRange(min=1), default=default, show_default=True,
                        metavar="M", help=help)


def scales_option(default: str | None = "0.08,0.1", help: str = "Object scales in metres."):
    return click.option("--scales", default=default, show_default=default is not None, metavar="S1,S2,...", help=help)


def backend_option(default: str | None = "sapien",
                   help: str = "Trial backend: an engine's short name (its current version) or a versioned id."):
    """``--backend``: a short name or any versioned id the trial registry holds."""
    return click.option("--backend", type=RegistryChoice(_backend_names), default=default,
                        show_default=default is not None, help=help)
protocol_option = click.option("--protocol", default=None, metavar="ID", help="Trial protocol id (default: the current one).")


def seed_option(help: str | None = None):
    return click.option("--seed", type=int, default=0, show_default=True, help=help)


def keep_option(help: str):
    return click.option("--keep", type=click.IntRange(min=1), default=None, metavar="N", help=help)


def disc_option(help: str):
    return click.option("--disc", default=None, metavar="DIR|default", help=help)


def apply(*decorators):
    """One decorator of several click options (the last applies first, as when stacked)."""

    def decorate(function):
        for decorator in reversed(decorators):
            function = decorator(function)
        return function

    return decorate


#: How a command runs its stages: the three options ``executor`` reads.
execution_options = apply(workers_option, address_option, executor_option)


# --- checks, before anything heavy is imported, Ray starts or ROOT is made ----------------------
def _parse_list(text: str, convert: type, what: str, option: str) -> tuple:
    try:
        values = tuple(convert(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise click.BadParameter(f"'{text}' is not a comma-separated list of {what}", param_hint=option) from None
    return values


def parse_scales(text: str | None) -> tuple[float, ...]:
    from ugg.conventions import SCALES

    if not text:
        return SCALES
    scales = _parse_list(text, float, "numbers", "--scales")
    if not scales or any(not 0.0 < s < 1.0 for s in scales):
        raise click.BadParameter("scales are object radii in metres, each in (0, 1)", param_hint="--scales")
    return scales


def parse_rounds(text: str | None) -> tuple[int, ...] | None:
    if not text:
        return None
    rounds = _parse_list(text, int, "round numbers", "--rounds")
    if not rounds or any(r < 0 for r in rounds):
        raise click.BadParameter("round numbers are non-negative integers", param_hint="--rounds")
    return rounds


def split_ids(text: str | None) -> tuple[str, ...]:
    """``ID,ID,...`` as a tuple, blanks dropped."""
    return tuple(part.strip() for part in (text or "").split(",") if part.strip())


def check_labelling_inputs(root: str, objects_spec: str, generator: str, backend: str, protocol: str | None,
                           scales: str | None, hand: str = "shadow") -> tuple[float, ...]:
    """The checks of every command that labels: one ``error:`` line for bad input; the parsed scales."""
    from pipeline.inputs import check_backend, check_generator, check_objects, check_protocol, check_root

    check_root(root, must_exist=False)
    check_objects(objects_spec, "--objects")
    check_generator(generator, hand=hand)
    check_protocol(check_backend(backend), protocol)
    return parse_scales(scales)


def check_keep(keep: int | None, candidates_per_object: int | None = None, *, disc: str | None = "",
               ranked_by: str = "--disc") -> None:
    """``--keep N`` ranks candidates by a discriminator: it needs one (``disc`` ``None``: not given;
    the default ``""`` is for a command that brings its own) and keeps at most what is drawn."""
    from pipeline.inputs import bad

    if keep is None:
        return
    if disc is None:
        raise bad("--keep", f"needs {ranked_by}: candidates are ranked by a discriminator")
    if candidates_per_object is not None and keep > candidates_per_object:
        raise bad("--keep", f"keeps {keep} of {candidates_per_object} candidates: at most --candidates-per-object")


def check_disc(disc: str | None, keep: int | None, candidates_per_object: int | None = None, hand: str = "shadow") -> None:
    """``--disc`` names a discriminator checkpoint it can load, and ``--keep`` fits it (:func:`check_keep`)."""
    check_keep(keep, candidates_per_object, disc=disc)
    if disc is None:
        return
    from pipeline.inputs import bad, refuse_recorded_credentials
    from workers.scorers import describe_scorer

    refuse_recorded_credentials(disc, "--disc")
    try:
        describe_scorer(disc, keep, hand=hand)
    except ValueError as exc:
        raise bad("--disc", str(exc)) from None


def check_leases_free(root: str, leases: Callable[[object], Iterable[object]]) -> None:
    """Refuse (``LeaseHeld``, exit 75) before Ray starts when another driver holds one of the ``leases``
    (a function of the opened ``Root``); a root that does not exist yet holds none."""
    import os

    if "://" not in root and not os.path.isdir(root):
        return
    from workers.storage import Root

    for lease in leases(Root.open(root)):
        lease.check_free()


# --- running -----------------------------------------------------------------------------------
def make_runner(kind: str, address: str | None, workers: int | None, ctx: CliContext, *, announce: bool = True,
                max_in_flight: int | None = None):
    """The runner of a command and its Ray session (``None`` inline); see :func:`running`."""
    import logging

    from orchestration.runner import InlineRunner, RayRunner

    if kind == "inline":
        return InlineRunner(), None
    from orchestration.runtime import cluster_address, start_ray

    session = start_ray(cluster_address(address), workers, log_level=logging.INFO if ctx.debug else logging.WARNING)
    where = f"Ray cluster {session.address}" if not session.embedded else f"embedded Ray on 127.0.0.1 ({session.cpus:g} CPUs)"
    if announce:
        ctx.say(f"executor: {where}")
    return RayRunner(max_in_flight=max_in_flight), session


def stop_ray(session) -> None:
    """Stop the Ray session a command started (``None``: it ran without one)."""
    if session is not None:
        from orchestration.runtime import stop_ray as stop

        stop(session)


@contextmanager
def running(kind: str, address: str | None, workers: int | None, ctx: CliContext, **options):
    """The command's runner, inline in this process or on Ray (embedded or a cluster), stopped after.
    Ray's own start-up lines are kept out of the terminal unless ``--debug``; ``announce`` says which
    executor runs (``executor: ...``)."""
    runner, session = make_runner(kind, address, workers, ctx, **options)
    try:
        yield runner
    finally:
        stop_ray(session)


@contextmanager
def ray_session(address: str | None):
    """A Ray session attached to ``address`` for the length of the block, none without one (the trainers
    run plain torch locally)."""
    session = None
    if address:
        from orchestration.runtime import start_ray

        session = start_ray(address, None)
    try:
        yield
    finally:
        stop_ray(session)


def table_console(stderr: bool = False):
    """A rich console for tables: the terminal's width on a terminal; piped, no width limit, so
    that ids and paths come out whole for grep and scripts."""
    from rich.console import Console

    stream = sys.stderr if stderr else sys.stdout
    if stream.isatty():
        return Console(stderr=stderr)
    return Console(stderr=stderr, width=100_000, no_color=True)


class Progress:
    """What a command has done so far, on stderr. On a terminal: progress bars, one per named step, gone
    when done; a bar appears with the first update, so a command with nothing to do shows none. Piped
    (cron, a log file): a line per finished shard, and per step at most one line every
    :attr:`LINE_EVERY_S` seconds plus its last, each with the seconds since the command began, so a
    long run is never silent. Retries are said either way; nothing at all with --quiet."""

    #: The shortest gap between two piped lines of one step (its last line always comes).
    LINE_EVERY_S = 5.0

    def __init__(self, quiet: bool, clock: Callable[[], float] | None = None):
        import time

        self._quiet = quiet
        self._lines = not quiet and not sys.stderr.isatty()
        self._progress = None
        self._bars: dict[str, object] = {}
        self._clock = clock or time.monotonic
        self._started = self._clock()
        self._first: dict[str, int] = {}
        self._last_line: dict[str, float] = {}
        self._shards = [0, 0]  # written, of

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        if self._progress is not None:
            self._progress.__exit__(*exc)

    def _say(self, text: str) -> None:
        click.echo(f"{text} ({self._clock() - self._started:.0f} s)", err=True)

    def _bar(self, name: str, total: int | None):
        if self._quiet or not sys.stderr.isatty():
            return None
        if self._progress is None:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
            from rich.progress import Progress as Bars

            self._progress = Bars(
                TextColumn("[bold]{task.description:<18}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                console=Console(stderr=True), transient=True,
            )
            self._progress.__enter__()
        if name not in self._bars:
            self._bars[name] = self._progress.add_task(name, total=total)
        return self._bars[name]

    def update(self, name: str, done: int, total: int | None) -> None:
        """Step ``name`` stands at ``done`` of ``total``."""
        bar = self._bar(name, total)
        if bar is not None:
            self._progress.update(bar, completed=done, total=total)
        if not self._lines:
            return
        # What was done before this command (cached objects, written shards) is no progress of its own.
        first = self._first.setdefault(name, done)
        now = self._clock()
        if done > first and (done == total or now - self._last_line.get(name, -self.LINE_EVERY_S) >= self.LINE_EVERY_S):
            self._last_line[name] = now
            self._say(f"{name}: {done}/{total if total is not None else '?'}")

    def step(self, name: str) -> Callable[[int, int], None]:
        """``update`` for one named step, as the ``(done, total)`` callbacks of the orchestration take it."""
        return lambda done, total: self.update(name, done, total)

    def event(self, kind: str, info: dict) -> None:
        """A round engine's event (``prepare``, ``plan``, ``written``, ``retry``)."""
        if kind == "retry" and not self._quiet:
            message = f"retry shard {info['shard']} (attempt {info['attempt']}): {info['reason']}"
            if self._progress is None:
                click.echo(message, err=True)
            else:
                self._progress.console.print(message)
        elif kind == "prepare":
            self.update("prepare-decompose", info["done"], info["total"])
        elif kind == "plan":
            self._shards = [info["skipped"], info["total"]]
            bar = self._bar("sample+simulate", info["total"])
            if bar is not None:
                self._progress.update(bar, completed=info["skipped"], total=info["total"])
        elif kind == "written":
            self._shards[0] += 1
            bar = self._bar("sample+simulate", None)
            if bar is not None:
                self._progress.advance(bar)
            if self._lines:
                self._say(f"sample+simulate: shard {self._shards[0]}/{self._shards[1]} written")
