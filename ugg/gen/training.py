"""Training stages of the UGG generator (paper §5 "Learning"): hand VAE, object VAE, then the diffusion model.

Each stage is one function of a ``TrainConfig``, a batch source and an output
folder, independent of where the data come from:

    train_hand_vae(config, batches, out_dir)
    train_object_vae(config, batches, out_dir)
    train_diffusion(config, batches, out_dir, hand_vae_dir=..., object_vae_dir=...)

``batches(first_step)`` returns an iterable of batches starting at global step
``first_step`` (a resumed run asks for the step it resumes from). A batch is a
mapping of numpy arrays, all in the scaled object frame, metres:
``points`` (B, 2048, 3) float32, ``hand_pose`` (B, pose_dim) float32 (translation |
rot6d | the hand's joints, ``ugg.conventions``) and ``anchors`` (B, 5, 3) float32; a
stage reads only the keys it needs (hand VAE: ``hand_pose``; object VAE:
``points``).

Outputs in ``out_dir``: the final checkpoint (``model.safetensors`` +
``config.json``, ``ugg.models.checkpoint``; the diffusion stage's is the whole
generator, both VAEs included, kind ``ugg-generator``), ``loss.jsonl`` (one
JSON object per logged step) and ``loss.png``. Every ``checkpoint_every``
steps the full training state (weights, Adam's moments, step, the torch RNG)
is saved under ``resume/step-NNNNNNNN/`` as a checkpoint (safetensors, nothing
pickled) and ``resume/LATEST`` names it; a rerun after a kill continues from
there and, given the same batches, reaches the same weights bit for bit as a
run that was never stopped.

Ray Train: ``ray_train_loop_per_worker`` is a ``train_loop_per_worker`` for
``ray.train.torch.TorchTrainer`` running the same stage functions; with a
process group of several workers the gradients are averaged by
``torch.distributed.all_reduce`` after each backward pass (no DDP wrapper, so
the models' own methods keep working), each worker draws its own batches and
noise, and only rank 0 writes files.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import uuid
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ugg.errors import BadInput, UnknownName
from ugg.gen.codec import LatentCodec, LatentStatistics
from ugg.gen.config import GeneratorConfig, preset
from ugg.gen.denoiser import Modalities, UViTDenoiser
from ugg.gen.diffusion import diffusion_loss, make_scheduler
from ugg.gen.hand_vae import HandVAE
from ugg.gen.model import GENERATOR_KIND
from ugg.gen.normalization import normalize_joints, normalize_points
from ugg.gen.object_vae import ObjectVAE
from ugg.models.checkpoint import CheckpointError, atomic_write_bytes, load_checkpoint, save_checkpoint

Batch = Mapping[str, np.ndarray]
#: batches(first_step) -> batches for steps first_step, first_step + 1, ...
BatchSource = Callable[[int], Iterable[Batch]]
#: report(metrics, checkpoint_dir or None): called after each logged step (Ray Train's report).
Reporter = Callable[[dict, "str | None"], None]

HAND_VAE_KIND = "ugg-hand-vae"
OBJECT_VAE_KIND = "ugg-object-vae"

LOSS_LOG = "loss.jsonl"
LOSS_PLOT = "loss.png"
RESUME = "resume"
#: Batches that measure the latent scales before the diffusion stage trains.
CALIBRATION_BATCHES = 16
#: Object clouds whose (frozen) latents the diffusion stage keeps.
OBJECT_LATENT_CACHE = 4096


@dataclass(frozen=True)
class TrainConfig:
    """One stage's training settings.

    Adam with a cosine learning rate from ``learning_rate`` to
    ``min_learning_rate`` over ``steps`` (Table 3: Adam, 2e-4, cosine to 2e-6).
    ``clean_probability`` is the diffusion stage's chance that a modality is
    kept clean, ``grasp_fraction`` its share of steps at grasp mode's condition
    (``ugg.gen.diffusion``). ``data_digests`` (e.g. the training
    shards' sha256) and ``command`` are recorded in the checkpoint's config.
    """

    preset: str = "cpu"
    #: The registered hand the preset is sized for (``ugg.gen.config.preset``) and whose grasps it learns.
    hand: str = "shadow"
    steps: int = 1000
    learning_rate: float = 2e-4
    min_learning_rate: float = 2e-6
    checkpoint_every: int = 200
    log_every: int = 10
    seed: int = 0
    clean_probability: float = 0.25
    grasp_fraction: float = 0.0
    device: str = "cpu"
    data_digests: tuple[tuple[str, str], ...] = ()
    command: str = ""
    #: Weights hash of the generator checkpoint this run was warm-started from ("" for none).
    init_from_sha256: str = ""

    def __post_init__(self) -> None:
        if self.steps < 1 or self.checkpoint_every < 1 or self.log_every < 1 or not 0 <= self.grasp_fraction <= 1:
            raise BadInput(f"invalid training config: {self}")
        preset(self.preset, self.hand)

    def to_dict(self) -> dict:
        data = asdict(self)
        data["data_digests"] = [list(pair) for pair in self.data_digests]
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        # A state saved before grasp_fraction existed trained without grasp steps.
        data = {"grasp_fraction": 0.0, **data}
        data["data_digests"] = tuple(tuple(pair) for pair in data.get("data_digests", ()))
        return cls(**data)


def cosine_learning_rate(config: TrainConfig, step: int) -> float:
    """The learning rate of step ``step`` (0-based) on the cosine from ``learning_rate`` to ``min_learning_rate``."""
    progress = min(step / max(config.steps - 1, 1), 1.0)
    return config.min_learning_rate + 0.5 * (config.learning_rate - config.min_learning_rate) * (1 + math.cos(math.pi * progress))


# ---------------------------------------------------------------------------- stages


class _NetworkTraining:
    """What differs between the generator's three trainings (hand VAE, object VAE, diffusion; train-gen's
    "stages", not the pipeline's ``workers.stages.Stage``): the model, its loss and its final checkpoint."""

    kind: str

    def __init__(self, generator_config: GeneratorConfig, device: torch.device):
        self.generator_config = generator_config
        self.device = device

    def build(self) -> nn.Module:
        raise NotImplementedError

    def loss(self, model: nn.Module, batch: Batch, generator: torch.Generator) -> tuple[torch.Tensor, dict]:
        raise NotImplementedError

    def model_config(self) -> dict:
        raise NotImplementedError

    def final_tensors(self, model: nn.Module) -> dict[str, torch.Tensor]:
        return dict(model.state_dict())

    def tensor(self, batch: Batch, key: str) -> torch.Tensor:
        if key not in batch:
            raise UnknownName(f"the {self.kind} stage needs batches with {key!r}, got {sorted(batch)}")
        return torch.as_tensor(np.asarray(batch[key], dtype=np.float32), device=self.device)


class _HandVAETraining(_NetworkTraining):
    kind = HAND_VAE_KIND

    def build(self) -> nn.Module:
        return HandVAE(self.generator_config.hand_vae)

    def loss(self, model, batch, generator):
        from ugg.conventions import POSE_JOINTS

        from ugg.hand.registry import get_hand

        joints = self.tensor(batch, "hand_pose")[:, POSE_JOINTS]
        return model.loss(normalize_joints(get_hand(self.generator_config.hand), joints), generator)

    def model_config(self) -> dict:
        return self.generator_config.hand_vae.to_dict()


class _ObjectVAETraining(_NetworkTraining):
    kind = OBJECT_VAE_KIND

    def build(self) -> nn.Module:
        return ObjectVAE(self.generator_config.object_vae)

    def loss(self, model, batch, generator):
        return model.loss(normalize_points(self.tensor(batch, "points")), generator)

    def model_config(self) -> dict:
        return self.generator_config.object_vae.to_dict()


class _DiffusionTraining(_NetworkTraining):
    kind = GENERATOR_KIND

    def __init__(self, generator_config, device, codec: LatentCodec, train: TrainConfig, vae_sources: dict):
        from ugg.gen.geometry import EstimateGeometry

        super().__init__(generator_config, device)
        self.codec = codec.to(device).eval()
        self.scheduler = make_scheduler(generator_config.schedule)
        self.clean_probability = train.clean_probability
        self.grasp_fraction = train.grasp_fraction
        self.vae_sources = vae_sources
        self.geometry = EstimateGeometry(self.codec, self.scheduler) if generator_config.denoiser.hand_geometry else None
        self._latents: dict[bytes, tuple[torch.Tensor, torch.Tensor]] = {}

    def build(self) -> nn.Module:
        return UViTDenoiser(self.generator_config.denoiser, self.codec.hand)

    def object_latents(self, points: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised (g_o, l_o) of each point cloud of a batch.

        The object VAE is frozen here, so a cloud's posterior mean is computed
        once and kept (a dataset has a few hundred (object, scale) clouds, each
        32 KiB of latents); each is encoded on its own, so its latent is the
        same bytes whichever batch first met it, and a resumed run matches.
        """
        keys = [hashlib.blake2b(row.tobytes(), digest_size=16).digest() for row in points]
        for index, key in enumerate(keys):
            if key not in self._latents:
                if len(self._latents) >= OBJECT_LATENT_CACHE:
                    self._latents.pop(next(iter(self._latents)))
                cloud = torch.as_tensor(points[index : index + 1], device=self.device)
                self._latents[key] = self.codec.raw_object(cloud)
        statistics = self.codec.statistics
        object_global = statistics["object_global"].standardize(torch.cat([self._latents[key][0] for key in keys]))
        object_local = statistics["object_local"].standardize(torch.cat([self._latents[key][1] for key in keys]))
        return object_global, object_local

    def encode(self, batch: Batch):
        """Clean modalities of a batch."""
        points = np.ascontiguousarray(batch["points"], dtype=np.float32) if "points" in batch else None
        if points is None:
            raise UnknownName(f"the {self.kind} stage needs batches with 'points', got {sorted(batch)}")
        object_global, object_local = self.object_latents(points)
        hand = self.codec.encode_hand(self.tensor(batch, "hand_pose"))
        anchors = self.codec.encode_anchors(self.tensor(batch, "anchors"))
        return Modalities(object_global, object_local, hand, anchors)

    def loss(self, model, batch, generator):
        x0 = self.encode(batch)
        parts = diffusion_loss(
            model,
            self.scheduler,
            x0,
            generator,
            self.clean_probability,
            total_timesteps=self.generator_config.denoiser.timesteps,
            grasp_fraction=self.grasp_fraction,
            geometry=self.geometry,
        )
        return parts.total, {
            "object_global": parts.object_global,
            "object_local": parts.object_local,
            "hand": parts.hand,
            "anchors": parts.anchors,
        }

    def model_config(self) -> dict:
        return {
            **self.generator_config.to_dict(),
            "vae_sources": self.vae_sources,
            "latent_statistics": self.codec.statistics.to_dict(),
        }

    def final_tensors(self, model):
        return generator_tensors(self.codec, model)


def generator_tensors(codec: LatentCodec, denoiser: nn.Module) -> dict[str, torch.Tensor]:
    """The tensors of a generator checkpoint: ``hand_vae.*`` (where the fingers are a VAE code),
    ``object_vae.*`` and ``denoiser.*``."""
    tensors = {f"hand_vae.{name}": value for name, value in codec.hand_vae.state_dict().items()} if codec.hand_vae else {}
    tensors.update({f"object_vae.{name}": value for name, value in codec.object_vae.state_dict().items()})
    tensors.update({f"denoiser.{name}": value for name, value in denoiser.state_dict().items()})
    return tensors


# ---------------------------------------------------------------------------- public stage functions


def warm_start_tensors(init_from: str | os.PathLike | None, prefix: str, config: TrainConfig) -> dict[str, torch.Tensor] | None:
    """The ``prefix`` part (``hand_vae.``, ``object_vae.``, ``denoiser.``) of a generator checkpoint, float32,
    to start a stage from; ``None`` without one. The checkpoint's weights hash must be ``config.init_from_sha256``."""
    if init_from is None:
        return None
    tensors, document = load_checkpoint(init_from, GENERATOR_KIND)
    if document["weights_sha256"] != config.init_from_sha256:
        raise CheckpointError(str(init_from), f"weights hash {document['weights_sha256'][:12]} is not the "
                                              f"warm start the training config names ({config.init_from_sha256[:12] or 'none'})")
    if document["config"].get("preset") != config.preset:
        raise CheckpointError(str(init_from), f"warm start is preset {document['config'].get('preset')!r}, "
                                              f"this run trains {config.preset!r}")
    recorded_hand = (document["config"].get("hand") or {"id": "shadow"})["id"]
    if recorded_hand != config.hand:
        raise CheckpointError(str(init_from), f"warm start is for hand {recorded_hand!r}, this run trains hand {config.hand!r}")
    return {name[len(prefix):]: value.float() if value.is_floating_point() else value
            for name, value in tensors.items() if name.startswith(prefix)}


def train_hand_vae(config: TrainConfig, batches: BatchSource, out_dir: str | os.PathLike, *, report: Reporter | None = None,
                   init_from: str | os.PathLike | None = None) -> dict:
    """Train the hand VAE (from ``init_from``'s hand VAE when given); returns the final metrics
    (also in ``out_dir/config.json``)."""
    stage = _HandVAETraining(preset(config.preset, config.hand), torch.device(config.device))
    return _train(stage, config, batches, Path(out_dir), report, warm_start_tensors(init_from, "hand_vae.", config))


def train_object_vae(config: TrainConfig, batches: BatchSource, out_dir: str | os.PathLike, *, report: Reporter | None = None,
                     init_from: str | os.PathLike | None = None) -> dict:
    """Train the object VAE on object point clouds (from ``init_from``'s when given); returns the final metrics."""
    stage = _ObjectVAETraining(preset(config.preset, config.hand), torch.device(config.device))
    return _train(stage, config, batches, Path(out_dir), report, warm_start_tensors(init_from, "object_vae.", config))


def train_diffusion(
    config: TrainConfig,
    batches: BatchSource,
    out_dir: str | os.PathLike,
    *,
    hand_vae_dir: str | os.PathLike | None,
    object_vae_dir: str | os.PathLike,
    report: Reporter | None = None,
    init_from: str | os.PathLike | None = None,
    statistics: LatentStatistics | None = None,
) -> dict:
    """Train the U-ViT on latents of the trained VAEs (frozen), from ``init_from``'s denoiser
    when given; the final checkpoint in ``out_dir`` is a whole generator (kind ``ugg-generator``)
    that ``UGGGenerator`` loads. ``hand_vae_dir`` is None for a preset whose fingers are the joints.

    The latent statistics are measured on the first batches of the source, or taken as given
    (``statistics``: a warm start keeps its model's, so the denoiser sees the latent it learned)."""
    from ugg.hand.registry import get_hand

    generator_config = preset(config.preset, config.hand)
    codec = LatentCodec(get_hand(config.hand), generator_config.hand_vae if generator_config.uses_hand_vae else None,
                        generator_config.object_vae)
    vaes = [("object_vae", codec.object_vae, object_vae_dir, OBJECT_VAE_KIND, generator_config.object_vae)]
    if codec.hand_vae is not None:
        if hand_vae_dir is None:
            raise BadInput(f"preset {config.preset!r} encodes the fingers with the hand VAE: pass hand_vae_dir")
        vaes.insert(0, ("hand_vae", codec.hand_vae, hand_vae_dir, HAND_VAE_KIND, generator_config.hand_vae))
    sources = {}
    for name, module, directory, kind, vae_config in vaes:
        tensors, document = load_checkpoint(directory, kind)
        if document["config"] != vae_config.to_dict():
            raise CheckpointError(str(directory), f"{name} config {document['config']} is not preset {config.preset!r}'s")
        module.load_state_dict({key: value.float() if value.is_floating_point() else value for key, value in tensors.items()})
        sources[name] = document["weights_sha256"]
    stage = _DiffusionTraining(generator_config, torch.device(config.device), codec, config, sources)
    if statistics is None:
        # Measured on the first batches of the source, so a resumed run measures the same ones.
        calibration = [batch for _, batch in zip(range(CALIBRATION_BATCHES), batches(0))]
        raw = [stage.encode(batch) for batch in calibration]  # the codec's statistics are the identity here
        statistics = LatentStatistics.measure(Modalities(*(torch.cat(parts) for parts in zip(*raw))), codec.hand_code,
                                              per_dimension=generator_config.latent_normalization == "per-dimension")
    codec.statistics = statistics
    return _train(stage, config, batches, Path(out_dir), report, warm_start_tensors(init_from, "denoiser.", config))


# ---------------------------------------------------------------------------- the loop


def _world() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def _train(stage: _NetworkTraining, config: TrainConfig, batches: BatchSource, out_dir: Path, report: Reporter | None,
           initial: dict[str, torch.Tensor] | None = None) -> dict:
    rank, world = _world()
    chief = rank == 0
    torch.manual_seed(config.seed)  # only module initialisation reads the global RNG; it is re-seeded here
    model = stage.build().to(stage.device)
    if initial is not None:
        try:
            model.load_state_dict(initial)
        except RuntimeError as error:
            raise CheckpointError(stage.kind, f"warm-start weights do not fit ({str(error).strip().splitlines()[0]})") from None
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    generator = torch.Generator(device="cpu").manual_seed(config.seed * 1_000_003 + rank)
    step = _resume(out_dir, stage, config, model, optimizer, generator, rank)
    if chief:
        out_dir.mkdir(parents=True, exist_ok=True)
        _truncate_log(out_dir / LOSS_LOG, step)
    model.train()
    last: dict = {}
    iterator = iter(batches(step))
    while step < config.steps:
        try:
            batch = next(iterator)
        except StopIteration:
            raise BadInput(f"the batch source ended at step {step} of {config.steps}") from None
        learning_rate = cosine_learning_rate(config, step)
        for group in optimizer.param_groups:
            group["lr"] = learning_rate
        optimizer.zero_grad(set_to_none=True)
        total, parts = stage.loss(model, batch, generator)
        total.backward()
        if world > 1:
            for parameter in model.parameters():
                if parameter.grad is not None:
                    torch.distributed.all_reduce(parameter.grad)
                    parameter.grad /= world
        optimizer.step()
        step += 1
        last = {"step": step, "loss": float(total.detach()), "lr": learning_rate, **parts}
        checkpoint_dir = None
        if step % config.checkpoint_every == 0 or step == config.steps:
            checkpoint_dir = _save_resume(out_dir, stage, config, model, optimizer, generator, step) if chief else None
        if step % config.log_every == 0 or step == config.steps:
            if chief:
                with open(out_dir / LOSS_LOG, "a") as log:
                    log.write(json.dumps(last, sort_keys=True) + "\n")
            if report is not None:
                report(last, checkpoint_dir)
    metrics = {key: value for key, value in last.items() if key != "lr"}
    if chief:
        model.eval()
        save_checkpoint(
            out_dir,
            stage.final_tensors(model),
            {
                "kind": stage.kind,
                "config": stage.model_config(),
                "metrics": metrics,
                "data_digests": dict(config.data_digests),
                "training": config.to_dict(),
            },
        )
        plot_loss(out_dir / LOSS_LOG, out_dir / LOSS_PLOT, title=stage.kind)
    return metrics


def _state_tensors(model: nn.Module, optimizer: torch.optim.Optimizer, generator: torch.Generator) -> dict:
    tensors = {f"model.{name}": value for name, value in model.state_dict().items()}
    for index, state in optimizer.state_dict()["state"].items():
        for name, value in state.items():
            tensors[f"optimizer.{index}.{name}"] = torch.as_tensor(value)
    tensors["rng.torch"] = generator.get_state()
    return tensors


def _save_resume(out_dir, stage, config, model, optimizer, generator, step) -> str:
    """The training state at ``step`` as ``resume/step-NNNNNNNN`` (written aside, renamed in), then ``LATEST``."""
    resume = out_dir / RESUME
    resume.mkdir(parents=True, exist_ok=True)
    name = f"step-{step:08d}"
    staging = resume / f".{name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    groups = [{key: value for key, value in group.items() if key != "params"} for group in optimizer.state_dict()["param_groups"]]
    save_checkpoint(
        staging,
        _state_tensors(model, optimizer, generator),
        {
            "kind": f"{stage.kind}-training-state",
            "config": stage.model_config(),
            "step": step,
            "training": config.to_dict(),
            "optimizer_param_groups": groups,
        },
    )
    target = resume / name
    if target.exists():
        shutil.rmtree(target)
    os.replace(staging, target)
    atomic_write_bytes(resume / "LATEST", name.encode())
    for old in resume.iterdir():
        if old.name not in (name, "LATEST"):
            shutil.rmtree(old, ignore_errors=True) if old.is_dir() else old.unlink(missing_ok=True)
    return str(target)


def _resume(out_dir, stage, config, model, optimizer, generator, rank) -> int:
    """Load the latest training state into model/optimizer/generator; the step it reached (0 if none)."""
    latest = out_dir / RESUME / "LATEST"
    if not latest.exists():
        return 0
    directory = out_dir / RESUME / latest.read_text().strip()
    tensors, document = load_checkpoint(directory, f"{stage.kind}-training-state")
    if document["config"] != stage.model_config():
        raise CheckpointError(str(directory), "training state was written for another model config")
    saved = TrainConfig.from_dict(document["training"])
    same = dict(steps=config.steps, checkpoint_every=config.checkpoint_every, log_every=config.log_every, device=config.device)
    if replace(saved, **same) != config:
        raise CheckpointError(str(directory), f"training state was written with other settings: {saved}")
    model.load_state_dict({name[len("model.") :]: value for name, value in tensors.items() if name.startswith("model.")})
    state: dict[int, dict] = {}
    for name, value in tensors.items():
        if name.startswith("optimizer."):
            _, index, key = name.split(".", 2)
            state.setdefault(int(index), {})[key] = value
    groups = optimizer.state_dict()["param_groups"]
    for group, saved_group in zip(groups, document["optimizer_param_groups"]):
        group.update({key: tuple(value) if isinstance(value, list) else value for key, value in saved_group.items()})
    optimizer.load_state_dict({"state": state, "param_groups": groups})
    if rank == 0:
        generator.set_state(tensors["rng.torch"])
    else:  # other ranks continue from their own seeds shifted by the step: independent, reproducible
        generator.manual_seed(config.seed * 1_000_003 + rank + 7919 * int(document["step"]))
    return int(document["step"])


def _truncate_log(path: Path, step: int) -> None:
    """Drop log lines after ``step`` (written after the last saved state, before a kill)."""
    if not path.exists():
        return
    kept = [line for line in path.read_text().splitlines() if line.strip() and json.loads(line)["step"] <= step]
    atomic_write_bytes(path, ("\n".join(kept) + "\n").encode() if kept else b"")


def read_loss_log(path: str | os.PathLike) -> list[dict]:
    """The records of a ``loss.jsonl``."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def plot_loss(log_path: str | os.PathLike, png_path: str | os.PathLike, title: str = "") -> None:
    """A PNG of the loss columns of ``log_path`` against the step, written atomically: the total on top and
    each part in its own panel below, each on its own log scale (a VAE's KL and its reconstruction differ
    by orders of magnitude, and one shared axis made both unreadable). Entries of exactly 0 (a part no
    example of that step trained, e.g. the object's at grasp mode's condition) are gaps, not points at a
    floor that squashed the axis."""
    from ugg.plots import figure, png_bytes

    records = read_loss_log(log_path)
    columns = sorted({key for record in records for key in record} - {"step", "lr", "loss"})
    panels = ["loss", *columns] if records else ["loss"]
    drawn = figure(7, 1.6 + 1.3 * len(panels))
    axes = drawn.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    steps = [record["step"] for record in records]
    for axis, key in zip(axes, panels):
        values = np.array([record.get(key, np.nan) for record in records], dtype=float)
        values[values <= 0] = np.nan
        # Markers as well as lines: a part logged only now and then (between gaps) is points, not nothing.
        axis.plot(steps, values, linewidth=1.5 if key == "loss" else 0.8, marker=".", markersize=2)
        if np.isfinite(values).any():
            axis.set_yscale("log")
        axis.set_ylabel(key, fontsize=8)
        axis.tick_params(labelsize=7)
    axes[0].set_title(title)
    axes[-1].set_xlabel("step")
    drawn.tight_layout()
    atomic_write_bytes(png_path, png_bytes(drawn))


# ---------------------------------------------------------------------------- Ray Train


def ray_train_loop_per_worker(loop_config: dict) -> None:
    """A ``train_loop_per_worker`` for ``ray.train.torch.TorchTrainer`` running one stage.

    ``loop_config``: ``stage`` ("hand_vae" | "object_vae" | "diffusion"),
    ``train`` (``TrainConfig.to_dict()``), ``out_dir`` (a folder every worker
    can read; rank 0 writes it), ``make_batches(rank, world_size) ->
    BatchSource`` (picklable), and for the diffusion stage ``hand_vae_dir`` and
    ``object_vae_dir``, and optionally ``init_from`` (a generator checkpoint to
warm-start from). Metrics go to ``ray.train.report`` after each logged
    step, with the resume state as the checkpoint when one was just written.
    """
    import ray.train
    import ray.train.torch

    context = ray.train.get_context()
    rank, world = context.get_world_rank(), context.get_world_size()
    config = TrainConfig.from_dict({**loop_config["train"], "device": str(ray.train.torch.get_device())})
    batches = loop_config["make_batches"](rank, world)

    def report(metrics: dict, checkpoint_dir: str | None) -> None:
        checkpoint = ray.train.Checkpoint.from_directory(checkpoint_dir) if checkpoint_dir else None
        ray.train.report(metrics, checkpoint=checkpoint)

    stage = loop_config["stage"]
    out_dir = loop_config["out_dir"]
    init_from = loop_config.get("init_from")
    if stage == "hand_vae":
        train_hand_vae(config, batches, out_dir, report=report, init_from=init_from)
    elif stage == "object_vae":
        train_object_vae(config, batches, out_dir, report=report, init_from=init_from)
    elif stage == "diffusion":
        train_diffusion(
            config,
            batches,
            out_dir,
            hand_vae_dir=loop_config["hand_vae_dir"],
            object_vae_dir=loop_config["object_vae_dir"],
            report=report,
            init_from=init_from,
        )
    else:
        raise BadInput(f"unknown stage {stage!r}; known: hand_vae, object_vae, diffusion")


__all__ = [
    "GENERATOR_KIND",
    "HAND_VAE_KIND",
    "OBJECT_VAE_KIND",
    "BatchSource",
    "TrainConfig",
    "generator_tensors",
    "plot_loss",
    "ray_train_loop_per_worker",
    "read_loss_log",
    "train_diffusion",
    "train_hand_vae",
    "train_object_vae",
]
