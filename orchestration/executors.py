"""Interchangeable executors for pipeline stages.

A stage is a plain object with a ``name``, declared ``resources`` and a
``process(item)`` method; it runs without Ray in unit tests. An executor maps a
stage over items and yields ``(index, outcome)`` pairs as they complete, where
an outcome is the stage's result or a :class:`StageFailure` (the item raised or
its worker died); one bad item never stops the others.
"""

from __future__ import annotations

import hashlib
import traceback
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol


@dataclass(frozen=True)
class Resources:
    """What one call of a stage needs, as Ray would schedule it."""

    cpus: float = 1.0
    gpus: float = 0.0


class Stage(Protocol):
    name: str
    resources: Resources

    def process(self, item: Any) -> Any: ...


@dataclass(frozen=True)
class StageFailure:
    """An item that raised or whose worker died."""

    stage: str
    reason: str
    traceback_digest: str | None = None
    worker_died: bool = False


def failure_from_exception(stage: str, exc: BaseException) -> StageFailure:
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    return StageFailure(stage=stage, reason=f"{type(exc).__name__}: {exc}", traceback_digest=_digest(text))


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _run_one(stage: Stage, item: Any) -> Any:
    try:
        return stage.process(item)
    except Exception as exc:  # a failing item is data, not a crash of the run
        return failure_from_exception(stage.name, exc)


@dataclass
class InlineExecutor:
    """Runs items one after the other in this process: tests, debugging, ``--workers 1``."""

    name: str = "inline"

    def map(self, stage: Stage, items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        for index, item in enumerate(items):
            yield index, _run_one(stage, item)


@dataclass
class RayExecutor:
    """Runs each item as a Ray task with the stage's declared resources.

    Tasks are retried by Ray when their worker process dies (``max_retries``);
    after that the item comes back as a ``StageFailure`` with
    ``worker_died=True``.
    """

    max_retries: int = 2
    name: str = "ray"
    _remote_cache: dict[str, Any] = field(default_factory=dict, repr=False)

    def map(self, stage: Stage, items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        import ray

        remote = ray.remote(_run_one).options(
            num_cpus=stage.resources.cpus,
            num_gpus=stage.resources.gpus,
            max_retries=self.max_retries,
            name=stage.name,
        )
        stage_ref = ray.put(stage)
        pending = {remote.remote(stage_ref, item): index for index, item in enumerate(items)}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            ref = done[0]
            index = pending.pop(ref)
            try:
                outcome = ray.get(ref)
            except ray.exceptions.RayError as exc:
                outcome = StageFailure(stage=stage.name, reason=f"worker died: {type(exc).__name__}", worker_died=True)
            yield index, outcome
