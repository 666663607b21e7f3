"""The one progress display, piped (stderr not a terminal, as under cron or pytest's capture): a line per
finished shard, per step at most one line every few seconds plus its last, nothing for what was already done."""

from __future__ import annotations

from pipeline.cli.common import Progress


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_piped_progress_prints_lines_for_work_done_and_none_for_what_was_there(capsys):
    clock = Clock()
    with Progress(quiet=False, clock=clock) as progress:
        progress.event("prepare", {"done": 5, "total": 8})  # five objects were catalogued before: no line
        clock.now += 2
        progress.event("prepare", {"done": 6, "total": 8})
        clock.now += 1
        progress.event("prepare", {"done": 7, "total": 8})  # one second after the last line: held back
        clock.now += 1
        progress.event("prepare", {"done": 8, "total": 8})  # the last always comes
        progress.event("plan", {"todo": 2, "skipped": 2, "total": 4})
        clock.now += 30
        progress.event("written", {"part": 0, "shard": 2, "rows": 8})
        progress.event("written", {"part": 0, "shard": 3, "rows": 8})
        progress.event("retry", {"shard": 1, "attempt": 2, "reason": "worker died"})
    assert capsys.readouterr().err.splitlines() == [
        "prepare-decompose: 6/8 (2 s)", "prepare-decompose: 8/8 (4 s)",
        "sample+simulate: shard 3/4 written (34 s)", "sample+simulate: shard 4/4 written (34 s)",
        "retry shard 1 (attempt 2): worker died",
    ]


def test_nothing_to_do_and_quiet_print_nothing(capsys):
    with Progress(quiet=False) as progress:
        progress.event("prepare", {"done": 8, "total": 8})
        progress.event("plan", {"todo": 0, "skipped": 4, "total": 4})
    with Progress(quiet=True) as progress:
        progress.event("written", {"part": 0, "shard": 0, "rows": 1})
        progress.update("train-gen", 10, 10)
    assert capsys.readouterr().err == ""
