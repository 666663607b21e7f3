"""The training function as a Ray Train loop: two CPU workers (DDP over gloo), a failure, a resume."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.disc.synthetic import batch_sources, synthetic_rows
from ugg.disc.model import load_discriminator
from ugg.disc.train import STATE_FOLDER, STATE_KIND
from ugg.models.checkpoint import load_checkpoint

pytestmark = pytest.mark.slow


def _failing_once(train_batches, marker: Path):
    """Batches that raise once, in the second epoch, as a worker lost mid-epoch would."""

    def batches(epoch, rank, world_size):
        for index, batch in enumerate(train_batches(epoch, rank, world_size)):
            if epoch == 1 and index == 1 and rank == 0 and not marker.exists():
                marker.touch()
                raise RuntimeError("simulated worker failure")
            yield batch

    return batches


def test_torch_trainer_runs_fails_once_and_resumes_from_its_checkpoint(tmp_path):
    from ray.train import FailureConfig, RunConfig, ScalingConfig
    from ray.train.torch import TorchTrainer

    from orchestration.runtime import start_ray, stop_ray
    from ugg.disc.train import train_loop_per_worker

    train = synthetic_rows(8, 16, 128, seed=5)
    validation = synthetic_rows(4, 16, 128, seed=6, first_object=100)
    train_batches, validation_batches = batch_sources(train, validation, batch_size=16, seed=0)
    marker = tmp_path / "failed-once"
    out = tmp_path / "out"
    session = start_ray(None, 2)
    try:
        trainer = TorchTrainer(
            train_loop_per_worker,
            train_loop_config={
                "train_config": {
                    "model": {"width": 32, "n_centres": 16, "group_size": 16, "heads": 4},
                    "epochs": 3,
                    "torch_threads": 1,
                },
                "train_batches": _failing_once(train_batches, marker),
                "validation_batches": validation_batches,
                "out_dir": str(out),
                "data_digests": {"shards": "test"},
            },
            scaling_config=ScalingConfig(num_workers=2, use_gpu=False),
            run_config=RunConfig(
                name="disc", storage_path=str(tmp_path / "ray"), failure_config=FailureConfig(max_failures=1)
            ),
        )
        result = trainer.fit()
    finally:
        stop_ray(session)
    assert marker.exists()  # the failure happened, and the run still finished
    assert result.metrics["epoch"] == 3
    with result.checkpoint.as_directory() as folder:
        _, state = load_checkpoint(folder, STATE_KIND)
    assert state["epochs_done"] == 3
    assert [entry["epoch"] for entry in state["history"]] == [1, 2, 3]
    assert state["run_starts"] == [0, 1]  # restarted after epoch 1 from Ray's checkpoint, not from scratch
    _, document = load_discriminator(out)
    assert document["epochs_done"] == 3 and document["data_digests"] == {"shards": "test"}
    assert sorted(path.name for path in (out / STATE_FOLDER).iterdir()) == ["epoch-0002", "epoch-0003"]
