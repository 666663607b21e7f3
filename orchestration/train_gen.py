"""``ugg-pipeline train-gen``: the UGG generator trained from a root's labelled shards.

Three stages, each resumable on its own (``ugg.gen.training``), run in order
into ``OUT/stages/``: the hand VAE on the successful grasps (presets whose
fingers are a VAE code only), the object VAE on every catalogued object's point
clouds, then the diffusion model on the latents of both. A warm start
(``--init-from``) keeps its checkpoint's VAEs and latent statistics as they are
(written into the stage folders byte for byte) and trains the diffusion model
only, so the denoiser goes on seeing the latent it learned; ``retrain_vaes``
trains the VAEs again and measures new statistics. The finished generator is written to ``OUT`` itself
(``model.safetensors`` + ``config.json``), so ``--generator ugg:OUT`` samples
from it. A rerun of a finished request returns at once; a killed one resumes
at the stage and step it reached.

Data: successful, error-free rows of the chosen rounds with their catalogue
point clouds (``workers.training_data``); rows without contact anchors (a
DexGraspNet replay) get them from the hand surface within η, as the seed
generator draws them, seeded by the grasp id. Objects are split as
``train-disc`` splits them (a seeded hash of the object id, or an explicit
held-out list): held-out objects never train any stage, and the object VAE's
Chamfer distance is reported on them.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from schemas.layout import CHECKPOINTS
from ugg.errors import BadInput
from workers.storage import LocalMirror, public_uri
from workers.dataset import Dataset, batch_points
from workers.training_data import GraspSource, Split, hand_rounds, split_objects

#: Diffusion steps of each preset when ``--steps`` is not given.
DEFAULT_STEPS = {"tiny": 300, "tiny-v2": 300, "cpu": 6000, "cpu-v2": 10000, "paper": 20000}
#: Share of the diffusion steps at grasp mode's condition (``ugg.gen.diffusion``) when
#: ``grasp_fraction`` is not given: the grasp-first presets spend most steps on the mode the pipeline samples.
DEFAULT_GRASP_FRACTION = {"tiny-v2": 0.75, "cpu-v2": 0.75}
#: η of the contact anchors drawn for rows that have none (the seed generator's default).
ANCHOR_ETA_M = 0.005
#: Point clouds per object-VAE batch (2048 points each).
OBJECT_BATCH = 8
STAGES = ("hand_vae", "object_vae", "diffusion")


@dataclass(frozen=True)
class GenTrainRequest:
    root: str
    rounds: tuple[int, ...] | None = None
    preset: str = "cpu"
    #: Diffusion steps; the hand VAE trains half as many, the object VAE a quarter. None: the preset's.
    steps: int | None = None
    out: str | None = None
    seed: int = 0
    validation_fraction: float = 0.2
    #: Object ids that never train (they are then the validation objects; otherwise a seeded fraction).
    held_out: tuple[str, ...] = ()
    #: Warm start: a generator checkpoint folder of the same preset.
    init_from: str | None = None
    batch_size: int = 32
    #: torch threads of a local run. One by default: on a shared 2-core machine two threads made a
    #: diffusion step 8x slower (16 s against 2 s), each small op waiting at OpenMP's barrier for a
    #: descheduled thread. Results are reproducible for one thread count.
    threads: int = 1
    #: Ray Train workers when a cluster address is given.
    workers: int = 1
    address: str | None = None
    #: Train on exactly the files of this dataset version (``versions/vNNNN.json``), checked by sha256.
    version: int | None = None
    #: Share of diffusion steps at grasp mode's condition; None: the preset's (``DEFAULT_GRASP_FRACTION``, else 0).
    grasp_fraction: float | None = None
    #: With ``init_from``: train the VAEs again and measure new latent statistics (default: keep the warm start's).
    retrain_vaes: bool = False
    #: The registered hand whose rounds the generator learns (every round of it, or ``rounds``, all of
    #: it); the preset is sized for it and the checkpoint records it.
    hand: str = "shadow"

    def diffusion_grasp_fraction(self) -> float:
        value = self.grasp_fraction if self.grasp_fraction is not None else DEFAULT_GRASP_FRACTION.get(self.preset, 0.0)
        if not 0 <= value <= 1:
            raise BadInput(f"--grasp-fraction must be in 0..1, got {value}")
        return value

    def stages(self) -> tuple[str, ...]:
        """The stages this request trains, in order: no hand VAE where the fingers are the joints."""
        from ugg.gen.config import preset

        return STAGES if preset(self.preset, self.hand).uses_hand_vae else STAGES[1:]

    def stage_steps(self) -> dict[str, int]:
        from ugg.gen.config import preset

        preset(self.preset, self.hand)  # a clear error for an unknown preset or hand
        diffusion = self.steps if self.steps is not None else DEFAULT_STEPS.get(self.preset, 6000)
        return {"hand_vae": max(diffusion // 2, 1), "object_vae": max(diffusion // 4, 1), "diffusion": diffusion}


def default_out(dataset: Dataset, name: str) -> str:
    """The checkpoint folder's location in the root: a local path, or a store URI."""
    return dataset.root.uri_of(f"{CHECKPOINTS.format(kind='gen')}/{name}")


def _shard_digests(dataset: Dataset, rounds: Sequence[int]) -> dict[str, str]:
    return {record.path: record.sha256 for k in rounds for _, _, record in dataset.manifest(k).shard_records()}


def _anchor_rng(grasp_id: str) -> np.random.Generator:
    return np.random.default_rng(int.from_bytes(hashlib.sha256(f"anchors|{grasp_id}".encode()).digest()[:8], "big"))


def _with_anchors(batch: dict, hand) -> dict:
    """``batch`` of ``hand``'s grasps with contact anchors for the rows that have none, drawn from the
    hand surface within η."""
    missing = np.flatnonzero(~np.asarray(batch["anchor_mask"], dtype=bool))
    if not len(missing):
        return batch
    import torch

    from ugg.seed.anchors import contact_anchors

    anchors = batch["anchors"].copy()
    for row in missing:
        anchors[row] = contact_anchors(hand, torch.as_tensor(batch["hand_pose"][row : row + 1]),
                                       torch.as_tensor(batch["points"][row]), ANCHOR_ETA_M,
                                       _anchor_rng(batch["grasp_id"][row]))[0]
    return {**batch, "anchors": anchors}


def grasp_batches(source: GraspSource, hand, batch_size: int, seed: int, rank: int = 0, world: int = 1):
    """A ``BatchSource`` of successful grasps of ``hand`` (a ``ugg.hand.registry.Hand``): seeded epochs
    of full batches (a short tail is left out, so every step sees ``batch_size`` rows); rank r of ``world`` takes every world-th batch."""

    def batches(first_step: int) -> Iterator[dict]:
        step, epoch = 0, 0
        while True:
            produced = False
            for index, batch in enumerate(source.batches(batch_size, seed=seed * 1_000_003 + epoch)):
                if len(batch["hand_pose"]) < batch_size or index % world != rank:
                    continue
                produced = True
                if step >= first_step:
                    yield _with_anchors(batch, hand)
                step += 1
            if not produced:
                raise BadInput(f"fewer than {batch_size * world} successful training rows: nothing to train on")
            epoch += 1

    return batches


def object_clouds(dataset: Dataset) -> tuple[np.ndarray, np.ndarray]:
    """(object ids (M,), point clouds (M, N, 3) float32) of every catalogued (object, scale)."""
    table = dataset.catalogue(["object_id", "scale", "points"])
    return np.asarray(table.column("object_id").to_pylist(), dtype=object), batch_points(table).astype(np.float32)


def cloud_batches(clouds: np.ndarray, batch_size: int, seed: int, rank: int = 0, world: int = 1):
    """A ``BatchSource`` of object point clouds: seeded permutations, ``batch_size`` clouds a step."""
    if len(clouds) < batch_size:
        batch_size = max(len(clouds), 1)
    if not len(clouds):
        raise BadInput("the catalogue has no point clouds to train the object VAE on")

    def batches(first_step: int) -> Iterator[dict]:
        step, epoch = 0, 0
        while True:
            order = np.random.default_rng(seed * 1_000_003 + epoch).permutation(len(clouds))
            for index, start in enumerate(range(0, len(order) - batch_size + 1, batch_size)):
                if index % world != rank:
                    continue
                if step >= first_step:
                    yield {"points": clouds[order[start : start + batch_size]]}
                step += 1
            epoch += 1

    return batches


def chamfer_report(object_vae_dir: str | Path, clouds: np.ndarray) -> float | None:
    """Mean Chamfer distance (metres) between clouds and their object-VAE reconstructions (posterior means)."""
    if not len(clouds):
        return None
    import torch

    from ugg.gen.normalization import denormalize_points, normalize_points
    from ugg.gen.object_vae import ObjectVAE, ObjectVAEConfig, chamfer_distance
    from ugg.gen.training import OBJECT_VAE_KIND
    from ugg.models.checkpoint import load_checkpoint

    tensors, document = load_checkpoint(object_vae_dir, OBJECT_VAE_KIND)
    model = ObjectVAE(ObjectVAEConfig(**document["config"])).eval()
    model.load_state_dict(tensors)
    distances = []
    with torch.no_grad():
        for cloud in clouds:
            points = torch.as_tensor(cloud[None])
            global_code, local = model.latent(normalize_points(points))
            decoded = denormalize_points(model.decode(global_code, local))[0].numpy()
            distances.append(chamfer_distance(cloud, decoded))
    return float(np.mean(distances))


def _stage_done(directory: Path, kind: str, training: dict) -> dict | None:
    """The final checkpoint's document when ``directory`` holds one made with exactly ``training``."""
    from ugg.models.checkpoint import CheckpointError, load_checkpoint

    if not (directory / "config.json").exists():
        return None
    try:
        _, document = load_checkpoint(directory, kind)
    except CheckpointError:
        return None
    return document if document.get("training") == training else None


def train_gen(request: GenTrainRequest, log: Callable[[str], None] = print,
              progress: Callable[[str, int, int], None] | None = None) -> dict:
    """Train (or resume) the generator of ``request``; returns ``{"out", "metrics", "split", "rows"}``.

    ``progress(stage, step, steps)`` is called after each logged step.
    """
    from ugg.gen.model import GENERATOR_KIND
    from ugg.models.checkpoint import load_checkpoint

    steps = request.stage_steps()
    if request.threads < 1:
        raise BadInput(f"--threads must be at least 1, got {request.threads}")
    dataset = Dataset.open(request.root, version=request.version)
    # A root's rounds of other hands are not this generator's data; --rounds naming one is refused.
    rounds = hand_rounds(dataset, request.rounds, request.hand)
    split: Split = split_objects(dataset, rounds, request.seed, request.validation_fraction, held_out=request.held_out)
    if not split.train_objects:
        raise BadInput(f"{dataset.root.public_uri}: no training objects left after holding out {len(split.validation_objects)}")
    grasps = GraspSource(dataset, rounds, "success", only_successful=True, objects=frozenset(split.train_objects))
    counts = grasps.counts()
    if counts["positives"] < request.batch_size:
        raise BadInput(f"{dataset.root.public_uri}: {counts['positives']} successful rows on the training objects of rounds "
                         f"{rounds}; train-gen needs at least a batch ({request.batch_size})")
    cloud_ids, all_clouds = object_clouds(dataset)
    is_held_out = np.isin(cloud_ids, list(split.validation_objects))
    clouds, held_clouds = all_clouds[~is_held_out], all_clouds[is_held_out]
    log(f"train: {counts['positives']} successful rows of {len(split.train_objects)} objects (rounds {rounds}), "
        f"{counts['error_rows']} error rows left out; object VAE: {len(clouds)} clouds; "
        f"held out: {len(split.validation_objects)} objects")

    init_sha = ""
    if request.init_from is not None:
        _, init_document = load_checkpoint(request.init_from, GENERATOR_KIND)
        init_sha = init_document["weights_sha256"]
    digests = _shard_digests(dataset, rounds)
    grasp_fraction = request.diffusion_grasp_fraction()
    keep_vaes = request.init_from is not None and not request.retrain_vaes
    key_parts = [sorted(digests.items()), split.to_dict(), request.preset, steps, request.seed, request.batch_size, init_sha]
    if grasp_fraction or keep_vaes:  # earlier requests keep their default folder names
        key_parts += [grasp_fraction, keep_vaes]
    from ugg.hand.registry import DEFAULT_HAND

    if request.hand != DEFAULT_HAND:  # the default hand's requests keep their folder names
        key_parts += [request.hand]
    data_key = hashlib.sha256(json.dumps(key_parts).encode()).hexdigest()[:12]
    location = request.out or default_out(dataset, f"{request.preset}-{data_key}")
    # On an object store the stages train in a local temporary copy of the folder (resume states
    # downloaded first) that is put back after every resume state and every stage.
    mirror = LocalMirror(location, prefix="train-gen")
    try:
        return _train_into(mirror, location, request, dataset, log, progress, steps, rounds, split, grasps, counts,
                           clouds, held_clouds, init_sha, digests, grasp_fraction, keep_vaes)
    finally:
        mirror.close()


def _train_into(mirror, location, request, dataset, log, progress, steps, rounds, split, grasps, counts, clouds,
                held_clouds, init_sha, digests, grasp_fraction, keep_vaes) -> dict:
    from ugg.gen.model import GENERATOR_KIND
    from ugg.gen.training import HAND_VAE_KIND, OBJECT_VAE_KIND, TrainConfig
    from ugg.models.checkpoint import load_checkpoint, save_checkpoint

    out = mirror.path
    stages_dir = out / "stages"
    data_digests = (("shards", hashlib.sha256(json.dumps(sorted(digests.items())).encode()).hexdigest()),
                    ("split", hashlib.sha256(json.dumps(split.to_dict()).encode()).hexdigest()))

    def config(stage: str) -> TrainConfig:
        return TrainConfig(preset=request.preset, hand=request.hand, steps=steps[stage], seed=request.seed, data_digests=data_digests,
                           command="ugg-pipeline train-gen", init_from_sha256=init_sha,
                           grasp_fraction=grasp_fraction if stage == "diffusion" else 0.0,
                           checkpoint_every=max(min(200, steps[stage] // 4), 1), log_every=max(min(10, steps[stage] // 10), 1))

    from ugg.hand.registry import get_hand

    hand = get_hand(request.hand)
    sources = {
        "hand_vae": lambda rank, world: grasp_batches(grasps, hand, request.batch_size, request.seed, rank, world),
        "object_vae": lambda rank, world: cloud_batches(clouds, OBJECT_BATCH, request.seed, rank, world),
        "diffusion": lambda rank, world: grasp_batches(grasps, hand, request.batch_size, request.seed + 1, rank, world),
    }
    kinds = {"hand_vae": HAND_VAE_KIND, "object_vae": OBJECT_VAE_KIND, "diffusion": GENERATOR_KIND}
    metrics: dict = {}
    stages = request.stages()
    statistics = None
    if keep_vaes:
        statistics = _keep_warm_start_vaes(request.init_from, stages_dir, [stage for stage in stages if stage != "diffusion"])
        log(f"VAEs and latent statistics kept from {request.init_from}")
    for stage in stages:
        directory = stages_dir / stage
        if keep_vaes and stage != "diffusion":
            metrics[stage] = {"kept_from": init_sha}
            continue
        stage_config = config(stage)
        done = _stage_done(directory, kinds[stage], stage_config.to_dict())
        if done is not None:
            log(f"{stage}: done ({steps[stage]} steps), kept")
            metrics[stage] = done.get("metrics", {})
            continue
        log(f"{stage}: training {steps[stage]} steps into {directory}")
        extra = {"init_from": request.init_from}
        if stage == "diffusion":
            extra.update(hand_vae_dir=str(stages_dir / "hand_vae") if "hand_vae" in stages else None,
                         object_vae_dir=str(stages_dir / "object_vae"), statistics=statistics)
        metrics[stage] = _run_stage(stage, stage_config, sources[stage], directory, extra, request, progress,
                                    mirror.sync if mirror.remote else None)
        mirror.sync()
    chamfer = {"held_out_m": chamfer_report(stages_dir / "object_vae", held_clouds),
               "train_m": chamfer_report(stages_dir / "object_vae", clouds[: max(len(held_clouds), 16)]),
               "held_out_clouds": len(held_clouds)}
    metrics["object_vae"] = {**metrics["object_vae"], "chamfer": chamfer}
    log(f"object VAE Chamfer: held-out {_fmt(chamfer['held_out_m'])} m, train {_fmt(chamfer['train_m'])} m")

    tensors, document = load_checkpoint(stages_dir / "diffusion", GENERATOR_KIND)
    final = {key: value for key, value in document.items() if key not in ("schema_version", "weights_sha256")}
    final.update({
        "command": "ugg-pipeline train-gen",
        "request": {key: public_uri(value) if key == "init_from" and value else value
                    for key, value in asdict(request).items() if key not in ("address", "root", "out")},
        "metrics": metrics,
        "data_digests": {"shards": digests, "rounds": rounds, "split": split.to_dict(), "rows": counts,
                         "catalogue_clouds": len(clouds), "dataset_version": request.version},
        "stage_weights": {stage: load_checkpoint(stages_dir / stage, kinds[stage])[1]["weights_sha256"] for stage in stages},
    })
    saved = save_checkpoint(out, tensors, final)
    mirror.sync()
    log(f"generator: {public_uri(location)} (weights {saved['weights_sha256'][:12]})")
    return {"out": str(location), "metrics": metrics, "split": split.to_dict(), "rows": counts}


def _keep_warm_start_vaes(init_from: str, stages_dir: Path, vae_stages: list[str]):
    """Write the warm start's VAEs as this run's VAE stages (their tensors unchanged, so their weights hashes
    are the warm start's parts) and return its latent statistics."""
    from ugg.gen.model import GENERATOR_KIND, load_generator
    from ugg.gen.training import HAND_VAE_KIND, OBJECT_VAE_KIND
    from ugg.models.checkpoint import load_checkpoint, save_checkpoint

    tensors, document = load_checkpoint(init_from, GENERATOR_KIND)
    kinds = {"hand_vae": HAND_VAE_KIND, "object_vae": OBJECT_VAE_KIND}
    for stage in vae_stages:
        prefix = f"{stage}."
        part = {name[len(prefix):]: value for name, value in tensors.items() if name.startswith(prefix)}
        save_checkpoint(stages_dir / stage, part, {"kind": kinds[stage], "config": document["config"][stage],
                                                   "metrics": {}, "kept_from": document["weights_sha256"]})
    return load_generator(init_from).codec.statistics


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.4f}"


def _run_stage(stage, config, make_batches, directory: Path, extra: dict, request: GenTrainRequest, progress,
               on_checkpoint=None) -> dict:
    from ugg.gen import training

    def report(record: dict, checkpoint: str | None) -> None:
        if checkpoint is not None and on_checkpoint is not None:
            on_checkpoint()  # a resume state was just written: put it where a rerun finds it
        if progress is not None:
            progress(stage, int(record["step"]), config.steps)

    if request.address is None:
        from ugg.torch_threads import torch_threads

        functions = {"hand_vae": training.train_hand_vae, "object_vae": training.train_object_vae,
                     "diffusion": training.train_diffusion}
        with torch_threads(request.threads):
            return functions[stage](config, make_batches(0, 1), directory, report=report, **extra)
    return _run_stage_on_ray(stage, config, make_batches, directory, extra, request)


def _run_stage_on_ray(stage, config, make_batches, directory: Path, extra: dict, request: GenTrainRequest) -> dict:
    """The same stage function under Ray Train's ``TorchTrainer`` (CPU or GPU workers of the cluster)."""
    import ray
    from ray.train import RunConfig, ScalingConfig
    from ray.train.torch import TorchTrainer

    from ugg.gen.training import ray_train_loop_per_worker

    use_gpu = ray.cluster_resources().get("GPU", 0) >= request.workers
    trainer = TorchTrainer(
        ray_train_loop_per_worker,
        train_loop_config={"stage": stage, "train": config.to_dict(), "out_dir": str(directory),
                           "make_batches": make_batches, **extra},
        scaling_config=ScalingConfig(num_workers=request.workers, use_gpu=use_gpu),
        run_config=RunConfig(name=f"train-gen-{directory.parent.parent.name}-{stage}",
                             storage_path=str(directory.parent / "ray-train")),
    )
    result = trainer.fit()
    return dict(result.metrics or {})
