"""Runners that execute any :class:`workers.stages.Chain` over a list of items.

Both runners yield ``(index, outcome, attempts)`` as items finish, where the
outcome is the last stage's result or a :class:`StageFailure`; one bad item
never stops the others.

- :class:`InlineRunner`: every item in this process, one after the other
  (tests, debugging, ``--executor inline``).
- :class:`RayRunner`: each fused group of stages (``Chain.fused``) runs in a
  pool of long-lived Ray actors holding the group's declared resources, so a
  worker builds its engine and generator once per round, not once per item.
  Items flow from one pool to the next by object reference; at most
  ``max_in_flight`` items are submitted at a time (memory stays bounded
  however many shards a round has).

The retry rule, in one place: an item whose worker *died* (segfault, OOM
kill, SIGKILL) is resubmitted, on a replacement actor, until it has had
``max_attempts``; then it comes back as a ``StageFailure`` with
``worker_died=True`` and the caller decides (a round labels the shard's items
one by one to isolate the one that kills its worker). An item whose stage
*raised* is not retried: the failure is deterministic and comes back at once.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from workers.stages import Chain, Stage, StageFailure, failure_from_exception, run_stages, setup_stage


class Runner(ABC):
    """What runs a :class:`~workers.stages.Chain` over items (datatrove's ``PipelineExecutor`` is the model):
    :meth:`run` is the one thing a runner implements; callers ask it, rather than its type, what it offers."""

    #: What ``executor:`` lines and manifests call it.
    name: ClassVar[str]

    @abstractmethod
    def run(self, chain: Chain, items: Sequence[Any],
            on_retry: Callable[[int, int, str], None] | None = None) -> Iterator[tuple[int, Any, int]]:
        """Yield ``(index, outcome, attempts)`` per item as it finishes; ``on_retry(index, attempt, reason)``
        hears each resubmission of an item whose worker died."""

    def map(self, stage: Stage, items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """One stage over ``items``: ``(index, outcome)`` as they finish."""
        for index, outcome, _ in self.run(Chain((stage,)), items):
            yield index, outcome

    def gpus(self) -> float:
        """GPUs its workers can be given (0: every stage runs on CPUs)."""
        return 0.0


class _StageWorker:
    """One fused group of stages as a worker holds it: set up on the first item, then applied to each.

    A ``setup()`` that raises becomes that item's :class:`StageFailure` (named after the stage, with its
    traceback digest) and is tried again on the next item, on every runner alike."""

    def __init__(self, stages: tuple[Stage, ...]):
        self.stages = stages
        self._set_up = False

    def process(self, work: Any) -> Any:
        if not self._set_up and not isinstance(work, StageFailure):
            for stage in self.stages:
                try:
                    setup_stage(stage)
                except Exception as exc:  # a worker that cannot set up fails its item, as a stage that raises does
                    return failure_from_exception(stage.name, exc)
            self._set_up = True
        return run_stages(self.stages, work)

    def ping(self) -> bool:
        return True


class InlineRunner(Runner):
    """Every item in this process, in order, one fused worker for the whole chain."""

    name = "inline"

    def run(self, chain: Chain, items: Sequence[Any], on_retry=None) -> Iterator[tuple[int, Any, int]]:
        worker = _StageWorker(chain.stages)
        for index, item in enumerate(items):
            yield index, worker.process(item), 1


@dataclass
class _Pool:
    stages: tuple[Stage, ...]
    size: int
    actor_class: Any
    actors: list
    load: dict

    def pick(self):
        actor = min(self.actors, key=lambda a: self.load[a])
        self.load[actor] += 1
        return actor

    def done(self, actor) -> None:
        if actor in self.load:
            self.load[actor] -= 1

    def replace_dead(self) -> None:
        import ray

        for actor in list(self.actors):
            try:
                ray.get(actor.ping.remote(), timeout=30)
            except Exception:
                self.actors.remove(actor)
                self.load.pop(actor, None)
                fresh = self.actor_class.remote(self.stages)
                self.actors.append(fresh)
                self.load[fresh] = 0


@dataclass
class RayRunner(Runner):
    """Fused stage groups as pools of Ray actors, with a bound on items in flight and one retry rule."""

    max_attempts: int = 3
    #: Items submitted at once. Default: one per worker where the chain fuses into one pool, so
    #: each worker takes its next item when it finishes (none waits behind another worker's last
    #: item at the end of a round); twice the first pool's workers where later pools need feeding.
    max_in_flight: int | None = None
    name: ClassVar[str] = "ray"

    def gpus(self) -> float:
        import ray

        return float(ray.cluster_resources().get("GPU", 0.0))

    def pool_sizes(self, chain: Chain, items: int) -> list[int]:
        """Actors per fused group: GPU groups get the cluster's GPUs, CPU groups share the CPUs left."""
        import ray

        resources = ray.cluster_resources()
        cpus, gpus = resources.get("CPU", 1.0), resources.get("GPU", 0.0)
        groups = chain.fused()
        sizes = [0] * len(groups)
        for i, group in enumerate(groups):
            need = group[0].resources
            if need.gpus > 0:
                sizes[i] = max(1, int(gpus // need.gpus))
                cpus -= need.cpus * sizes[i]
        cpu_groups = [i for i, g in enumerate(groups) if g[0].resources.gpus == 0]
        for i in cpu_groups:
            need = max(groups[i][0].resources.cpus, 1e-3)
            sizes[i] = max(1, math.floor(max(cpus, need) / len(cpu_groups) / need))
        return [max(1, min(size, items)) for size in sizes]

    def _pools(self, chain: Chain, items: int) -> list[_Pool]:
        import ray

        pools = []
        for group, size in zip(chain.fused(), self.pool_sizes(chain, items)):
            need = group[0].resources
            title = "_".join(stage.name.replace("-", "_") for stage in group)
            # The class name is what `ps` shows (ray::<name>): the stages a worker runs.
            actor_class = ray.remote(type(title, (_StageWorker,), {})).options(
                num_cpus=need.cpus, num_gpus=need.gpus, max_restarts=0, max_task_retries=0
            )
            actors = [actor_class.remote(group) for _ in range(size)]
            pools.append(_Pool(group, size, actor_class, actors, {a: 0 for a in actors}))
        return pools

    def run(self, chain: Chain, items: Sequence[Any], on_retry=None) -> Iterator[tuple[int, Any, int]]:
        """Yield ``(index, outcome, attempts)`` per item; ``on_retry(index, attempt, reason)`` hears each resubmission."""
        import ray

        if not items:
            return
        pools = self._pools(chain, len(items))
        bound = self.max_in_flight or (pools[0].size if len(pools) == 1 else 2 * pools[0].size)
        attempts = [0] * len(items)
        waiting = list(range(len(items)))[::-1]
        in_flight: dict[Any, tuple[int, list]] = {}

        def submit(index: int) -> None:
            attempts[index] += 1
            ref, used = items[index], []
            for pool in pools:
                actor = pool.pick()
                used.append((pool, actor))
                ref = actor.process.remote(ref)
            in_flight[ref] = (index, used)

        try:
            while waiting or in_flight:
                while waiting and len(in_flight) < bound:
                    submit(waiting.pop())
                [ref], _ = ray.wait(list(in_flight), num_returns=1)
                index, used = in_flight.pop(ref)
                for pool, actor in used:
                    pool.done(actor)
                try:
                    outcome = ray.get(ref)
                except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError, ray.exceptions.ObjectLostError) as exc:
                    for pool in pools:
                        pool.replace_dead()
                    if attempts[index] < self.max_attempts:
                        if on_retry is not None:
                            on_retry(index, attempts[index] + 1, _reason(exc))
                        waiting.append(index)
                        continue
                    outcome = StageFailure(
                        stage=chain.name, reason=f"worker died: {_reason(exc)}", worker_died=True, attempts=attempts[index]
                    )
                except ray.exceptions.RayTaskError as exc:
                    outcome = StageFailure(stage=chain.name, reason=_reason(exc), attempts=attempts[index])
                yield index, outcome, attempts[index]
        finally:
            for pool in pools:
                for actor in pool.actors:
                    ray.kill(actor, no_restart=True)

def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    first = text[0] if text else ""
    return f"{type(exc).__name__}: {first[:200]}"
