"""The stage contract: one small class per step, runnable without Ray.

A stage is a plain object with a ``name``, the ``resources`` one call needs,
an optional ``setup()`` that builds its heavy state once per worker (an engine,
a generator, a model), and ``process(work) -> work``. A :class:`Chain` is a
declared sequence of stages (a labelling round is sample → [score] →
simulate → write); the runners of :mod:`orchestration.runner` execute any
chain, inline or on Ray, and adding a stage is one class and one entry in the
chain. Consecutive stages with the same resources are *fused*: they run in
the same worker, one after the other, so a CPU-only round keeps every CPU busy
with whole shards instead of leaving a simulate pool idle while sampling runs.

Failures are data: a stage that raises, or whose worker dies, yields a
:class:`StageFailure` for that item and the other items go on.
"""

from __future__ import annotations

import hashlib
import traceback
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from ugg.errors import BadInput


@dataclass(frozen=True)
class Resources:
    """What one worker of a stage holds, as Ray schedules it: CPUs and GPUs."""

    cpus: float = 1.0
    gpus: float = 0.0

    def __post_init__(self) -> None:
        if self.cpus < 0 or self.gpus < 0:
            raise BadInput(f"resources must be non-negative, got {self}")


@runtime_checkable
class Stage(Protocol):
    name: str
    resources: Resources

    def process(self, work: Any) -> Any: ...


def setup_stage(stage: Stage) -> None:
    """Call a stage's ``setup()`` if it has one (heavy state, once per worker)."""
    setup = getattr(stage, "setup", None)
    if callable(setup):
        setup()


@dataclass(frozen=True)
class Chain:
    """Stages applied in order to each item; the last stage's result is the item's outcome."""

    stages: tuple[Stage, ...]

    def __post_init__(self) -> None:
        if not self.stages:
            raise BadInput("a chain needs at least one stage")

    @property
    def name(self) -> str:
        return " → ".join(stage.name for stage in self.stages)

    def fused(self) -> list[tuple[Stage, ...]]:
        """Runs of consecutive stages with equal resources: each run executes in one worker."""
        groups: list[list[Stage]] = []
        for stage in self.stages:
            if groups and groups[-1][-1].resources == stage.resources:
                groups[-1].append(stage)
            else:
                groups.append([stage])
        return [tuple(group) for group in groups]

    def without_last(self) -> Chain:
        return Chain(self.stages[:-1])


@dataclass(frozen=True)
class StageFailure:
    """An item that raised, or whose worker died on every attempt."""

    stage: str
    reason: str
    traceback_digest: str | None = None
    worker_died: bool = False
    attempts: int = 1


def failure_from_exception(stage: str, exc: BaseException) -> StageFailure:
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    return StageFailure(stage=stage, reason=f"{type(exc).__name__}: {exc}", traceback_digest=_digest(text))


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def run_stages(stages: tuple[Stage, ...], work: Any) -> Any:
    """Apply ``stages`` in order to one item; an exception becomes a ``StageFailure`` of its stage."""
    for stage in stages:
        if isinstance(work, StageFailure):
            return work
        try:
            work = stage.process(work)
        except Exception as exc:  # a failing item is data, not a crash of the run
            return failure_from_exception(stage.name, exc)
    return work
