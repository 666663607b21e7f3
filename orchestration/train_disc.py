"""``ugg-pipeline train-disc``: the physics discriminator trained from a root's labelled shards.

The data comes from the dataset reader in batches (``workers.training_data``):
``success`` or ``success_all6`` as the target, rows with an error status left
out and counted, the split by object (seeded hash, never by row). Training is
``ugg.disc.train.train_discriminator``: plain torch on this machine's CPU, or,
with a cluster address, the same function as Ray Train's
``train_loop_per_worker`` in a ``TorchTrainer``. The output folder holds the
checkpoint (``model.safetensors`` + ``config.json`` with the config, the
training shards' digests, the split and the metrics), the validation metrics
and the Fig. 8 plots; a killed run resumes from its last epoch.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from schemas.layout import CHECKPOINTS
from ugg.errors import BadInput
from workers.dataset import Dataset
from workers.storage import LocalMirror, public_uri, split_location
from workers.training_data import GraspSource, hand_rounds, split_objects


@dataclass(frozen=True)
class DiscTrainRequest:
    root: str
    rounds: tuple[int, ...] | None = None
    label: str = "success"
    epochs: int = 20
    out: str | None = None
    seed: int = 0
    validation_fraction: float = 0.2
    batch_size: int = 64
    #: Ray Train workers when a cluster address is given.
    workers: int = 1
    address: str | None = None
    #: Train on exactly the files of this dataset version (``versions/vNNNN.json``), checked by sha256.
    version: int | None = None
    #: Object ids that never train; given, they are the validation objects (``validation_fraction`` unused).
    held_out: tuple[str, ...] = ()
    #: Warm start: a discriminator checkpoint folder of the same model sizes (ignored when resuming).
    init_from: str | None = None
    #: ``DiscriminatorConfig`` fields in place of this version's defaults (e.g. ``{"hand_geometry": "pose"}``).
    model: dict = field(default_factory=dict)
    #: The registered hand whose rounds it learns from (every round of it, or ``rounds``, all of it).
    hand: str = "shadow"


def default_out(root: Dataset, name: str) -> str:
    """The checkpoint folder's location in the root: a local path, or a store URI."""
    return root.root.uri_of(f"{CHECKPOINTS.format(kind='disc')}/{name}")


def _shard_digests(dataset: Dataset, rounds: Sequence[int]) -> dict[str, str]:
    return {record.path: record.sha256 for k in rounds for _, _, record in dataset.manifest(k).shard_records()}


def train_disc(request: DiscTrainRequest, log: Callable[[str], None] = print) -> dict:
    """Train (or resume) the discriminator of ``request``; returns the last validation metrics and the paths."""
    from ugg.disc.train import TrainConfig, train_discriminator

    dataset = Dataset.open(request.root, version=request.version)
    rounds = hand_rounds(dataset, request.rounds, request.hand)
    if request.model.get("hand", request.hand) != request.hand:
        raise BadInput(f"--model names hand {request.model['hand']!r}, --hand is {request.hand!r}")
    split = split_objects(dataset, rounds, request.seed, request.validation_fraction, held_out=request.held_out)
    if not split.train_objects or not split.validation_objects:
        raise BadInput(f"need objects on both sides of the split, got {len(split.train_objects)} train and "
                         f"{len(split.validation_objects)} validation objects")
    train = GraspSource(dataset, rounds, request.label, objects=frozenset(split.train_objects))
    validation = GraspSource(dataset, rounds, request.label, objects=frozenset(split.validation_objects))
    balance = {"train": train.counts(), "validation": validation.counts()}
    for side, counts in balance.items():
        total = max(counts["rows"], 1)
        log(f"{side}: {counts['rows']} rows of {len(split.train_objects if side == 'train' else split.validation_objects)} "
            f"objects, {100 * counts['positives'] / total:.1f} % {request.label}; {counts['error_rows']} error rows left out")

    digests = _shard_digests(dataset, rounds)
    keyed = [sorted(digests.items()), request.label, split.to_dict()]
    warm_start = None
    if request.init_from is not None:
        from ugg.disc.model import load_discriminator

        # Checked as any checkpoint is (kind, schema, weights hash) before its config is trusted.
        warm_start, warm_document = load_discriminator(request.init_from)
        if warm_start.config.hand != request.hand:
            raise BadInput(f"--init-from {request.init_from}: a discriminator of hand {warm_start.config.hand!r}, "
                             f"not {request.hand!r}")
        keyed.append(warm_document["weights_sha256"])  # a warm start is other training: its own default folder
    if request.model:  # so is another model
        keyed.append(sorted(request.model.items()))
    if request.hand != "shadow":  # and another hand (a ShadowHand folder keeps its name)
        keyed.append(["hand", request.hand])
    data_key = hashlib.sha256(json.dumps(keyed).encode()).hexdigest()[:12]
    out = request.out or default_out(dataset, f"{request.label}-{data_key}")
    batch_size, seed = request.batch_size, request.seed

    def train_batches(epoch: int, rank: int, world_size: int):
        for index, batch in enumerate(train.batches(batch_size, seed=seed * 100_003 + epoch)):
            if index % world_size == rank:
                yield batch

    def validation_batches():
        return validation.batches(batch_size)

    model = {**request.model, "hand": request.hand}
    if warm_start is not None:
        # A warm start goes on training its source's model: a checkpoint from before a config field
        # existed (e.g. a loop's previous round) keeps what that field's absence means.
        model = {**warm_start.config.to_dict(), **model}
    config = TrainConfig(model=model, epochs=request.epochs, seed=request.seed,
                         torch_threads=1 if request.address is None else None)
    # An unknown or invalid model field fails here, before any batch is read; the catalogue's normals
    # travel in the batches only for a model that reads them.
    train.with_normals = validation.with_normals = config.model_config().needs_normals
    data_digests = {"shards": digests, "label": request.label, "rounds": rounds, "split": split.to_dict(),
                    "class_balance": balance, "dataset_version": request.version}
    extra = {"command": "ugg-pipeline train-disc", "request": _recorded(request)}
    # On an object store the run works in a local temporary copy of the folder (its train state
    # downloaded, so a killed run resumes from the store) and puts each epoch's files back there.
    mirror = LocalMirror(out, prefix="train-disc")
    try:
        if request.address is None:
            mirror.path.mkdir(parents=True, exist_ok=True)
            result = train_discriminator(config, train_batches, validation_batches, mirror.path,
                                         data_digests=data_digests, extra=extra, log=log, init_from=request.init_from,
                                         on_saved=mirror.sync if mirror.remote else None)
            metrics = result.metrics
        else:
            metrics = _train_on_ray(config, train_batches, validation_batches, mirror, data_digests, extra, request)
    finally:
        mirror.close()
    return {"out": str(out), "metrics": metrics, "split": split.to_dict(), "class_balance": balance}


def _recorded(request: DiscTrainRequest) -> dict:
    """The request as the checkpoint records it: no cluster address, locations without credentials."""
    recorded = {k: v for k, v in request.__dict__.items() if k != "address"}
    for key in ("root", "out", "init_from"):
        if recorded.get(key) is not None:
            recorded[key] = public_uri(recorded[key])
    return recorded


def _train_on_ray(config, train_batches, validation_batches, mirror, data_digests, extra, request) -> dict:
    """The same training function under Ray Train's ``TorchTrainer`` (CPU or GPU workers of the cluster)."""
    import ray
    from ray.train import ScalingConfig
    from ray.train.torch import TorchTrainer

    from ugg.disc.train import train_loop_per_worker

    use_gpu = ray.cluster_resources().get("GPU", 0) >= request.workers
    trainer = TorchTrainer(
        train_loop_per_worker,
        train_loop_config={"train_config": config.to_dict(), "train_batches": train_batches,
                           "validation_batches": validation_batches, "out_dir": str(mirror.path),
                           "data_digests": data_digests, "extra": extra, "init_from": request.init_from,
                           "on_saved": mirror.sync if mirror.remote else None},
        scaling_config=ScalingConfig(num_workers=request.workers, use_gpu=use_gpu),
        run_config=_run_config(f"train-disc-{split_location(mirror.location)[1]}", mirror),
    )
    result = trainer.fit()
    return dict(result.metrics or {})


def _run_config(name: str, mirror: LocalMirror):
    """Ray Train's run config: its own checkpoints beside the output folder (local), or in the store under the
    folder's ``ray-train/`` (an object-store root, reached through the root's pyarrow filesystem)."""
    from ray.train import RunConfig

    if mirror.remote:
        return RunConfig(name=name, storage_path=mirror.root.path("ray-train"), storage_filesystem=mirror.root.fs)
    return RunConfig(name=name, storage_path=str(Path(str(mirror.path)).parent / "ray-train"))
