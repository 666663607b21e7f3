"""Training the physics discriminator, independent of where the batches come from; resumable after a kill.

:func:`train_discriminator` takes a config, a callable yielding training
batches for an epoch, one yielding validation batches, and an output folder::

    train_batches(epoch: int, rank: int, world_size: int) -> Iterable[batch]
    validation_batches() -> Iterable[batch]

A batch is a mapping of numpy arrays: ``points`` (B, N, 3) float32,
``hand_pose`` (B, 31), ``anchors`` (B, 5, 3) float32 and ``anchor_mask`` (B,)
bool (both optional), ``normals`` (B, N, 3) float32 (outward, at
``points``; needed only by a model whose ``config.needs_normals``), ``label`` (B,) int64 (1 = success), ``object_id`` (B
strings) and optionally ``group_key`` (B hashables; the unit of Fig. 8's "n of
m", default ``object_id``). Resumed runs equal uninterrupted ones only if the
source yields the same batches for the same ``(epoch, rank, world_size)``:
seed its shuffle with the epoch.

The output folder::

    OUT/model.safetensors, OUT/config.json   the latest model (kind physics-discriminator)
    OUT/metrics.json, OUT/*.png              validation metrics and Fig. 8 curves of the last epoch
    OUT/train-state/epoch-NNNN/              model + AdamW state after NNNN epochs (kind
                                             physics-discriminator-train-state), the newest two kept

Every file is written under a temporary name and renamed; a run started on a
folder with a train state continues after its newest readable epoch. All
randomness of an epoch is drawn from generators seeded by ``(seed, epoch)``,
so the epoch number is the whole RNG state. Nothing is pickled.

The same function runs as a Ray Train ``train_loop_per_worker`` through
:func:`train_loop_per_worker` (a config dict): then the model is wrapped for
data-parallel training (``ray.train.torch.prepare_model``), rank 0 writes the
folder and every worker calls ``ray.train.report`` each epoch with rank 0's
train state as the checkpoint, and a restarted run resumes from
``ray.train.get_checkpoint()`` (Ray keeps it under the run's storage path).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import shutil
import time
import uuid
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ugg.disc.metrics import discriminator_metrics, write_metrics_report
from ugg.disc.model import (
    DiscriminatorConfig,
    PhysicsDiscriminator,
    discriminator_loss,
    load_discriminator,
    save_discriminator,
)
from ugg.errors import BadInput
from ugg.models.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from ugg.models.pointcloud import GroupingCache
from ugg.torch_threads import torch_threads

STATE_KIND = "physics-discriminator-train-state"
STATE_FOLDER = "train-state"

Batch = Mapping[str, Any]
TrainBatches = Callable[[int, int, int], Iterable[Batch]]
ValidationBatches = Callable[[], Iterable[Batch]]


@dataclass(frozen=True)
class TrainConfig:
    """Training settings; ``model`` holds :class:`DiscriminatorConfig` fields (defaults where absent)."""

    model: dict[str, Any] = field(default_factory=dict)
    epochs: int = 20
    learning_rate: float = 1e-3
    #: Cosine schedule per epoch from learning_rate down to this.
    min_learning_rate: float = 1e-5
    weight_decay: float = 1e-4
    grad_clip_norm: float = 1.0
    #: Seeds anything stochastic inside a training step (nothing by default). The weight
    #: initialisation has its own seed (``model["init_seed"]``); the data order is the batch source's.
    seed: int = 0
    #: Train states kept in OUT/train-state (the newest ones).
    keep_states: int = 2
    #: torch intra-op threads while training (None: leave as is). On a shared CPU one
    #: thread can be many times faster than two that wait for each other.
    torch_threads: int | None = None
    #: Distinct point clouds whose FPS + kNN grouping is kept between steps (about 4 KiB each).
    grouping_cache_size: int = 4096
    #: Where the model trains ("cpu", "cuda"); under Ray Train, prepare_model picks the worker's device.
    device: str = "cpu"

    @classmethod
    def from_value(cls, value: TrainConfig | Mapping[str, Any]) -> TrainConfig:
        if isinstance(value, TrainConfig):
            return value
        known = {item.name for item in dataclasses.fields(cls)}
        unknown = sorted(set(value) - known)
        if unknown:
            raise BadInput(f"unknown train config key(s): {', '.join(unknown)}")
        return cls(**value)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def model_config(self) -> DiscriminatorConfig:
        """The model this run trains: this version's defaults where ``model`` names no value."""
        return DiscriminatorConfig.with_overrides(self.model)

    def learning_rate_at(self, epoch: int) -> float:
        progress = epoch / max(self.epochs, 1)
        return self.min_learning_rate + 0.5 * (self.learning_rate - self.min_learning_rate) * (
            1 + math.cos(math.pi * progress)
        )


@dataclass
class TrainResult:
    """What a call did: ``start_epoch`` (epochs already done when it began), ``epochs_done``, the last
    validation ``metrics``, per-epoch ``history`` and the trained ``model`` (eval mode)."""

    out_dir: Path
    start_epoch: int
    epochs_done: int
    metrics: dict[str, Any]
    history: list[dict[str, Any]]
    model: PhysicsDiscriminator


def batch_tensors(batch: Batch, device: torch.device | str = "cpu") -> dict[str, torch.Tensor | None]:
    """A numpy batch as model inputs on ``device``: float32 points, pose, anchors, normals (if any); bool mask;
    int64 labels (if any)."""
    points = torch.from_numpy(np.ascontiguousarray(batch["points"], dtype=np.float32))
    tensors: dict[str, torch.Tensor | None] = {
        "points": points,
        "hand_pose": torch.from_numpy(np.ascontiguousarray(batch["hand_pose"], dtype=np.float32)),
        "anchors": None,
        "anchor_mask": None,
        "normals": None,
        "label": None,
    }
    if batch.get("normals") is not None:
        tensors["normals"] = torch.from_numpy(np.ascontiguousarray(batch["normals"], dtype=np.float32))
    if batch.get("anchors") is not None:
        tensors["anchors"] = torch.from_numpy(np.ascontiguousarray(batch["anchors"], dtype=np.float32))
        mask = batch.get("anchor_mask")
        tensors["anchor_mask"] = (
            torch.ones(points.shape[0], dtype=torch.bool) if mask is None else torch.from_numpy(np.asarray(mask, bool))
        )
    if batch.get("label") is not None:
        tensors["label"] = torch.from_numpy(np.asarray(batch["label"], dtype=np.int64))
    return {name: None if value is None else value.to(device) for name, value in tensors.items()}


def predict(
    model: PhysicsDiscriminator, batches: Iterable[Batch], groupings: GroupingCache | None = None
) -> dict[str, Any]:
    """Success probabilities, labels and group keys over ``batches`` (no gradients, eval mode)."""
    groupings = groupings or GroupingCache(model.group)
    model.eval()
    device = next(model.parameters()).device
    probabilities, labels, groups = [], [], []
    with torch.no_grad():
        for batch in batches:
            tensors = batch_tensors(batch, device)
            probabilities.append(
                model.success_probability(
                    tensors["points"],
                    tensors["hand_pose"],
                    tensors["anchors"],
                    tensors["anchor_mask"],
                    grouping=groupings(tensors["points"]),
                    normals=tensors["normals"],
                )
                .cpu()
                .numpy()
            )
            labels.append(tensors["label"].cpu().numpy())
            groups.extend(_group_keys(batch))
    return {
        "probabilities": np.concatenate(probabilities) if probabilities else np.zeros(0, np.float32),
        "labels": np.concatenate(labels) if labels else np.zeros(0, np.int64),
        "group_keys": groups,
    }


def train_discriminator(
    config: TrainConfig | Mapping[str, Any],
    train_batches: TrainBatches,
    validation_batches: ValidationBatches,
    out_dir: str | os.PathLike,
    *,
    data_digests: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
    log: Callable[[str], None] | None = None,
    init_from: str | os.PathLike | None = None,
    on_saved: Callable[[Path], None] | None = None,
) -> TrainResult:
    """Train (or continue training) a discriminator into ``out_dir``; see the module docstring.

    ``on_saved(out_dir)`` is called after each epoch's files are written (e.g. to copy the folder to an
    object store, so that a killed run resumes from there).

    ``data_digests`` (e.g. the training shards' digests and the split) and
    ``extra`` (e.g. the command line) go into every checkpoint's config.json;
    a folder whose train state was made with another config or other data
    digests is refused rather than continued. ``init_from`` (a discriminator
    checkpoint folder of the same model sizes) warm-starts a run that has no
    train state yet; its weights hash joins the data digests, so a resume
    continues only a run warm-started from the same weights.
    """
    return _train(
        TrainConfig.from_value(config),
        train_batches,
        validation_batches,
        Path(out_dir),
        dict(data_digests or {}),
        dict(extra or {}),
        log or (lambda message: None),
        ray_context=None,
        init_from=init_from,
        on_saved=on_saved,
    )


def train_loop_per_worker(loop_config: dict[str, Any]) -> None:
    """Ray Train entry point: ``TorchTrainer(train_loop_per_worker, train_loop_config={...})`` with keys
    ``train_config`` (dict), ``train_batches``, ``validation_batches`` (callables as above), ``out_dir``
    (a folder every worker can reach; only rank 0 writes it) and optionally ``data_digests``, ``extra``,
    ``init_from`` (a checkpoint folder every worker can reach), ``on_saved`` (as for :func:`train_discriminator`)."""
    import ray.train

    _train(
        TrainConfig.from_value(loop_config["train_config"]),
        loop_config["train_batches"],
        loop_config["validation_batches"],
        Path(loop_config["out_dir"]),
        dict(loop_config.get("data_digests") or {}),
        dict(loop_config.get("extra") or {}),
        print,
        ray_context=ray.train.get_context(),
        init_from=loop_config.get("init_from"),
        on_saved=loop_config.get("on_saved"),
    )


def _with_config_threads(train: Callable[..., TrainResult]) -> Callable[..., TrainResult]:
    """``train(config, ...)`` run with ``config.torch_threads`` torch threads when set (the caller's count is put back)."""
    @functools.wraps(train)
    def run(config: TrainConfig, *args, **kwargs) -> TrainResult:
        with torch_threads(config.torch_threads):
            return train(config, *args, **kwargs)

    return run


@_with_config_threads
def _train(
    config: TrainConfig,
    train_batches: TrainBatches,
    validation_batches: ValidationBatches,
    out_dir: Path,
    data_digests: dict[str, Any],
    extra: dict[str, Any],
    log: Callable[[str], None],
    ray_context,
    init_from: str | os.PathLike | None = None,
    on_saved: Callable[[Path], None] | None = None,
) -> TrainResult:
    rank = ray_context.get_world_rank() if ray_context is not None else 0
    world_size = ray_context.get_world_size() if ray_context is not None else 1
    model = PhysicsDiscriminator(config.model_config()).to(config.device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    initial = _initial_weights(init_from, model) if init_from is not None else None
    if initial is not None:
        data_digests = {**data_digests, "init_from_weights_sha256": initial[1]}
    identity = {"config": _state_identity(config), "data_digests": data_digests}

    state_root = out_dir / STATE_FOLDER
    if rank == 0:
        state_root.mkdir(parents=True, exist_ok=True)
        for leftover in state_root.glob(".tmp-*"):
            shutil.rmtree(leftover, ignore_errors=True)
    resumed = _latest_state(state_root, identity, ray_context, log)
    start_epoch, history, starts = 0, [], []
    if resumed is not None:
        tensors, document = resumed
        _restore(model, optimizer, tensors, document)
        start_epoch, history, starts = document["epochs_done"], document["history"], document["run_starts"]
        log(f"resuming after epoch {start_epoch} of {config.epochs}")
    elif initial is not None:
        model.load_state_dict(initial[0])
        log(f"warm start from {init_from}")
    # The epoch each call (first run, every resume) began at: the checkpoint's own record of its restarts.
    starts = [*starts, start_epoch]

    trained = model
    if world_size > 1:
        import ray.train.torch

        trained = ray.train.torch.prepare_model(model)
    device = next(model.parameters()).device
    # FPS + kNN depend on the cloud only: computed once per distinct cloud, not per row and epoch.
    groupings = GroupingCache(model.group, config.grouping_cache_size)
    metrics: dict[str, Any] = history[-1]["validation"] if history else {}
    for epoch in range(start_epoch, config.epochs):
        learning_rate = config.learning_rate_at(epoch)
        for group in optimizer.param_groups:
            group["lr"] = learning_rate
        trained.train()
        samples, loss_sum, started = 0, 0.0, time.perf_counter()
        with torch.random.fork_rng(devices=[]):
            # Anything stochastic in a layer (none by default) draws from (seed, epoch) only.
            torch.manual_seed(_epoch_seed(config.seed, epoch))
            for batch in train_batches(epoch, rank, world_size):
                tensors = batch_tensors(batch, device)
                logits = trained(
                    tensors["points"],
                    tensors["hand_pose"],
                    tensors["anchors"],
                    tensors["anchor_mask"],
                    grouping=groupings(tensors["points"]),
                    normals=tensors["normals"],
                )
                loss = discriminator_loss(logits, tensors["label"])
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if config.grad_clip_norm > 0:
                    torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip_norm)
                optimizer.step()
                samples += len(tensors["label"])
                loss_sum += float(loss.detach()) * len(tensors["label"])
        seconds = time.perf_counter() - started
        entry: dict[str, Any] = {
            "epoch": epoch + 1,
            "learning_rate": learning_rate,
            "train_samples": samples,
            "train_loss": loss_sum / samples if samples else None,
            "train_samples_per_second": samples / seconds if seconds > 0 else None,
        }
        state_dir = None
        if rank == 0:
            predictions = predict(model, validation_batches(), groupings)
            metrics = discriminator_metrics(
                predictions["labels"], predictions["probabilities"], predictions["group_keys"]
            )
            entry["validation"] = {key: metrics[key] for key in _SUMMARY_KEYS}
            history.append(entry)
            save_discriminator(
                out_dir,
                model,
                metrics=metrics,
                data_digests=data_digests,
                train_config=config.to_dict(),
                extra={**extra, "epochs_done": epoch + 1, "history": history, "run_starts": starts},
            )
            write_metrics_report(
                out_dir, predictions["labels"], predictions["probabilities"], predictions["group_keys"]
            )
            state_dir = _save_state(state_root, model, optimizer, identity, epoch + 1, history, starts, metrics)
            _prune_states(state_root, config.keep_states)
            if on_saved is not None:
                on_saved(out_dir)
            log(
                f"epoch {epoch + 1}/{config.epochs}: train loss {_format(entry['train_loss'], 4)}, "
                f"{_format(entry['train_samples_per_second'], 0)} samples/s; "
                f"validation AUC {_format(metrics['roc_auc'])}, "
                f"accuracy {_format(metrics['accuracy'])}, ECE {_format(metrics['expected_calibration_error'])}"
            )
        else:
            history.append(entry)
        if ray_context is not None:
            import ray.train

            checkpoint = ray.train.Checkpoint.from_directory(str(state_dir)) if state_dir is not None else None
            ray.train.report({"epoch": epoch + 1, **entry.get("validation", {})}, checkpoint=checkpoint)
    model.eval()
    return TrainResult(out_dir, start_epoch, max(start_epoch, config.epochs), metrics, history, model)


_SUMMARY_KEYS = ("rows", "positive_rate", "roc_auc", "accuracy", "expected_calibration_error", "log_loss")


def _format(value: float | None, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def _epoch_seed(seed: int, epoch: int) -> int:
    return int(np.random.SeedSequence([seed, epoch]).generate_state(1, dtype=np.uint64)[0] >> 1)


def _group_keys(batch: Batch) -> list:
    keys = batch.get("group_key")
    if keys is None:
        keys = batch["object_id"]
    return [tuple(key) if isinstance(key, list | np.ndarray) else key for key in keys]


def _state_identity(config: TrainConfig) -> dict[str, Any]:
    """What must match for a train state to be continued: the config but for bookkeeping settings."""
    identity = config.to_dict()
    identity["model"] = config.model_config().to_dict()
    for setting in ("keep_states", "grouping_cache_size", "device"):  # how, not what, is trained
        identity.pop(setting)
    return identity


def _save_state(
    state_root: Path,
    model: PhysicsDiscriminator,
    optimizer: torch.optim.Optimizer,
    identity: dict[str, Any],
    epochs_done: int,
    history: list[dict[str, Any]],
    run_starts: list[int],
    metrics: dict[str, Any],
) -> Path:
    """Write the train state for ``epochs_done`` into a temporary folder, then rename it into place."""
    optimizer_state = optimizer.state_dict()
    tensors = {f"model.{name}": value for name, value in model.state_dict().items()}
    scalars: dict[str, Any] = {}
    for index, values in optimizer_state["state"].items():
        for key, value in values.items():
            if isinstance(value, torch.Tensor):
                tensors[f"optimizer.{index}.{key}"] = value
            else:
                scalars[f"{index}.{key}"] = value
    document = {
        "kind": STATE_KIND,
        "config": identity["config"],
        "metrics": {key: metrics.get(key) for key in _SUMMARY_KEYS},
        "data_digests": identity["data_digests"],
        "epochs_done": epochs_done,
        "history": history,
        "run_starts": run_starts,
        "optimizer_param_groups": optimizer_state["param_groups"],
        "optimizer_scalars": scalars,
    }
    final = state_root / f"epoch-{epochs_done:04d}"
    temporary = state_root / f".tmp-epoch-{epochs_done:04d}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    save_checkpoint(temporary, tensors, document)
    if final.exists():  # written by a run killed before it pruned; the older states still stand meanwhile
        shutil.rmtree(final)
    os.rename(temporary, final)
    return final


def _prune_states(state_root: Path, keep: int) -> None:
    for old in sorted(state_root.glob("epoch-*"))[: -max(keep, 1)]:
        shutil.rmtree(old, ignore_errors=True)


def _latest_state(state_root: Path, identity: dict[str, Any], ray_context, log) -> tuple[dict, dict] | None:
    """The newest readable train state, checked against this run.

    Under Ray Train only ``ray.train.get_checkpoint()`` counts: every worker
    sees the same one, where the output folder may be on rank 0's node only.
    """
    candidates: list[tuple[int, dict, dict]] = []
    if ray_context is not None:
        import ray.train

        checkpoint = ray.train.get_checkpoint()
        if checkpoint is not None:
            with checkpoint.as_directory() as folder:
                tensors, document = load_checkpoint(folder, STATE_KIND)
            candidates.append((document["epochs_done"], tensors, document))
    else:
        for folder in sorted(state_root.glob("epoch-*"), reverse=True):
            try:
                tensors, document = load_checkpoint(folder, STATE_KIND)
            except CheckpointError as error:
                log(f"skipping unreadable train state: {error}")
                continue
            candidates.append((document["epochs_done"], tensors, document))
            break
    if not candidates:
        return None
    _, tensors, document = max(candidates, key=lambda candidate: candidate[0])
    for key in ("config", "data_digests"):
        if _jsonable(document[key]) != _jsonable(identity[key]):
            raise CheckpointError(
                str(state_root), f"train state was made with another {key}; use a new output folder to start over"
            )
    return tensors, document


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, sort_keys=True))


def _initial_weights(init_from: str | os.PathLike, model: PhysicsDiscriminator) -> tuple[dict, str]:
    """``(state dict, weights sha256)`` of the checkpoint at ``init_from``; a :class:`CheckpointError`
    in one line when its model sizes are not this run's (the weight initialisation seed may differ)."""
    source, document = load_discriminator(init_from)
    mine, theirs = model.config.to_dict(), source.config.to_dict()
    differing = [f"{key} {theirs[key]} vs {mine[key]}" for key in mine if key != "init_seed" and mine[key] != theirs[key]]
    if differing:
        raise CheckpointError(str(init_from), f"cannot warm-start from it: its model config differs from this run's "
                                              f"({', '.join(differing)})")
    return source.state_dict(), str(document["weights_sha256"])


def _restore(
    model: PhysicsDiscriminator, optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], document: dict
) -> None:
    model.load_state_dict(
        {name[len("model.") :]: value for name, value in tensors.items() if name.startswith("model.")}
    )
    state: dict[int, dict[str, Any]] = {}
    for name, value in tensors.items():
        if name.startswith("optimizer."):
            _, index, key = name.split(".", 2)
            state.setdefault(int(index), {})[key] = value
    for name, value in document["optimizer_scalars"].items():
        index, key = name.split(".", 1)
        state.setdefault(int(index), {})[key] = value
    optimizer.load_state_dict({"state": state, "param_groups": document["optimizer_param_groups"]})
