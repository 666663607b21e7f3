"""The stage runners: any chain, inline or on Ray actor pools, with fusion, a bound in flight and failures as data."""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass, field

import pytest

from orchestration.runner import InlineRunner, RayRunner
from workers.stages import Chain, Resources, StageFailure


@dataclass
class AddStage:
    amount: int
    name: str = "add"
    resources: Resources = field(default_factory=Resources)
    setups: int = 0

    def setup(self) -> None:
        self.setups += 1

    def process(self, work):
        if work == 13:
            raise ValueError("unlucky")
        return work + self.amount


@dataclass
class WhereStage:
    """Records the worker process that ran it (fused stages share one)."""

    name: str = "where"
    resources: Resources = field(default_factory=Resources)

    def process(self, work):
        return (work, os.getpid())


@dataclass
class SpanStage:
    """Returns when it started and ended (wall clock), to check how many items ran at once."""

    name: str = "span"
    resources: Resources = field(default_factory=Resources)

    def process(self, work):
        import time

        start = time.time()
        time.sleep(0.05)  # long enough that overlapping items would overlap in time
        return (start, time.time())


def test_chain_fuses_consecutive_stages_with_equal_resources():
    chain = Chain((AddStage(1), AddStage(2), AddStage(3, resources=Resources(cpus=1, gpus=1)), AddStage(4)))
    assert [len(group) for group in chain.fused()] == [2, 1, 1]
    assert chain.without_last().stages == chain.stages[:-1]
    with pytest.raises(ValueError):
        Chain(())


def test_inline_runner_applies_every_stage_and_turns_an_exception_into_a_failure():
    chain = Chain((AddStage(1), AddStage(10)))
    results = {i: outcome for i, outcome, _ in InlineRunner().run(chain, [0, 12, 5])}
    assert results[0] == 11 and results[2] == 16
    assert isinstance(results[1], StageFailure) and results[1].stage == "add" and "unlucky" in results[1].reason
    assert chain.stages[0].setups == 1  # heavy state built once, not per item


@dataclass
class BrokenSetupStage:
    """A stage whose heavy state cannot be built the first time (a checkpoint still being copied, say)."""

    name: str = "broken"
    resources: Resources = field(default_factory=Resources)
    attempts: int = 0

    def setup(self) -> None:
        self.attempts += 1
        if self.attempts == 1:
            raise OSError("checkpoint not there yet")

    def process(self, work):
        return work * 2


def test_inline_runner_reports_a_setup_failure_as_the_item_failure_and_sets_up_again():
    stage = BrokenSetupStage()
    results = {i: outcome for i, outcome, _ in InlineRunner().run(Chain((stage,)), [1, 2, 3])}
    assert isinstance(results[0], StageFailure) and results[0].stage == "broken"
    assert "checkpoint not there yet" in results[0].reason and results[0].traceback_digest
    assert results[1] == 4 and results[2] == 6 and stage.attempts == 2
    assert dict(InlineRunner().map(AddStage(5), [1, 2])) == {0: 6, 1: 7} and InlineRunner().gpus() == 0.0


@pytest.mark.slow
def test_ray_runner_gives_the_inline_results_with_fused_stages_in_one_worker_and_a_bound_in_flight():
    import ray

    from orchestration.runtime import start_ray, stop_ray

    session = start_ray(None, 2)
    try:
        chain = Chain((AddStage(1), AddStage(10), WhereStage()))
        items = list(range(20))
        inline = {i: o for i, o, _ in InlineRunner().run(Chain(chain.stages[:2]), items)}
        runner = RayRunner(max_in_flight=3)
        assert runner.pool_sizes(chain, len(items)) == [2]
        outcomes = {i: o for i, o, _ in runner.run(chain, items)}
        assert {i: o[0] if isinstance(o, tuple) else o for i, o in outcomes.items()}.keys() == inline.keys()
        for i, value in inline.items():
            if isinstance(value, StageFailure):
                assert isinstance(outcomes[i], StageFailure) and outcomes[i].reason == value.reason
            else:
                assert outcomes[i][0] == value
        workers = {o[1] for o in outcomes.values() if isinstance(o, tuple)}
        assert 1 <= len(workers) <= 2 and os.getpid() not in workers

        # With one item in flight, no two items are ever processed at once, though two workers exist.
        timed = {i: o for i, o, _ in RayRunner(max_in_flight=1).run(Chain((SpanStage(),)), list(range(6)))}
        spans = sorted(timed.values())
        assert all(earlier[1] <= later[0] for earlier, later in itertools.pairwise(spans))
        assert ray.is_initialized()
    finally:
        stop_ray(session)
