"""``ugg-v4``: candidates sampled from a trained UGG checkpoint, refined by test-time adaptation.

For each block of ``batch_size`` candidates of an object: the object's points
are encoded once (object VAE posterior mean), the hand and anchors are
generated in ``grasp`` mode (t_o = 0) by the chosen sampler, decoded (hand VAE
decoder, joints clamped, rot6d orthonormalised) and then adapted for
``tta_steps`` Adam steps against penetration and the anchors (``ugg.gen.tta``).
With ``tta_anchors="mesh"`` (the default) the generated anchors are first moved
to the closest point of the object's mesh, so that TTA pulls the hand onto the
surface rather than to where the network put the anchors (a median 5.8 mm off
it on the held-out objects); ``"generated"`` uses them as they come, as the
paper does. Candidates carry the anchors TTA used, in metres.

Determinism: block k of ``sample(obj, n, seed)`` draws from a torch generator
seeded by numpy ``SeedSequence([seed, k])``, and only CPU-deterministic ops are
used. Every block is ``batch_size`` candidates but the last, which holds what
remains, as ``seed-v3``'s do: a whole block does not depend on what follows it,
and DESIGN §3's "the index-th candidate does not depend on how many follow" is
kept by the round's plan, which draws each block of ``block_size`` candidates
by its own seeded call and continues a partial one by a draw of its own
(``workers.plan``). Versions: ``ugg-v1`` computed the last block at full
``batch_size`` and cut it, so a round of 4 candidates per object sampled 32 and
kept 4 (0.77 to 0.80 kept grasps per CPU s against 1.83 to 2.17 now, side by
side: ``benchmarks/README.md``, "Block sizes"); whole blocks are the same bytes in both.
``ugg-v3`` adds guided sampling (``guide``, ``ugg.gen.guidance``) and the checkpoints of issue 29's
design (joints instead of the hand VAE, per-dimension latent statistics, keypoint tokens); with
``guide=none`` a checkpoint of the earlier design gives ``ugg-v2``'s bytes. ``ugg-v4`` changes only
the TTA defaults: the paper's adaptation (``tta_objective=anchors``, 200 steps, no pull-back) gave way
to the seed's own optimiser started from the generated hands (``dexgraspnet``, pulled back 3 cm and
half opened, the seed's random contacts, best of 2 restarts of 300 steps), which took the shipped
checkpoint's held-out success from 30.2 % to 69.3 % on bench_tta's 192 slots (benchmarks/README.md,
"TTA objective"); ``ugg:,tta_objective=anchors,tta_steps=200,tta_retreat_m=0,tta_open_hand=0,
tta_contacts=anchors,tta_restarts=1`` gives ``ugg-v3``'s bytes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch

from ugg.conventions import N_CONTACTS
from ugg.errors import BadInput
from ugg.gen.denoiser import Modalities
from ugg.gen.diffusion import SAMPLERS, make_scheduler, sample
from ugg.gen.model import UGGModel, load_generator
from ugg.gen.tta import TTAParams, adapt, closest_on_mesh
from ugg.seed.anchors import contact_anchors
from ugg.seed.params import SeedParams
from ugg.generators.base import Candidates, Generator
from ugg.objects.instance import ObjectInstance
from ugg.torch_threads import torch_threads

#: Where the package's default checkpoint (``--generator ugg``) lives.
SHIPPED_CHECKPOINT = str(Path(__file__).resolve().parents[1] / "checkpoints" / "gen-default")

#: Reverse steps when a spec names a sampler but no ``steps``: DDPM runs the full chain (Algorithm 2);
#: DDIM 20, which after TTA labels as well as 50 on the held-out objects (44.1 % against 43.6 %)
#: at 0.7 of the cost (4.6 against 3.3 grasps per CPU second; benchmarks/README.md).
DEFAULT_STEPS = {"ddpm": 200, "ddim": 20}

#: What TTA pulls the hand's contacts to: ``mesh``, the generated anchors moved to the closest point of
#: the object's mesh (on the held-out objects, 42.5 % SAPIEN success against 38.6 % for the same
#: samples; benchmarks/README.md); ``generated``, the anchors as decoded (the paper).
TTA_ANCHORS = ("mesh", "generated")
#: ``ugg-v4``'s adaptation: the seed's optimiser from each generated hand, pulled back 3 cm and half
#: opened, with the seed's random contacts, best of 2 runs of 300 steps. On the shipped checkpoint's
#: 192 held-out bench_tta slots 69.3 % success against the paper's loss's 30.2 % (the seed: 71.4 %);
#: the generated anchors as contacts gave 45.8 % (benchmarks/README.md, "Lever 6").
DEFAULT_TTA = TTAParams(steps=300, objective="dexgraspnet", retreat_m=0.03, open_hand=0.5, contacts="random", restarts=2)

#: What guides the reverse steps (``ugg.gen.guidance``): nothing, the TTA energy of each step's x̂_0, the
#: shipped physics discriminator's −log p(success) (classifier guidance), or both.
GUIDES = ("none", "energy", "disc", "both")


@dataclass(frozen=True)
class UGGParams:
    """Everything that determines ``ugg-v4``'s output (recorded as ``generator_params``).

    ``checkpoint`` is the sha256 of the checkpoint's weights; ``sampler`` is
    ``ddpm`` or ``ddim`` with ``steps`` reverse steps (DDIM with η = ``eta``);
    ``tta_steps`` Adam steps of test-time adaptation at ``tta_learning_rate``
    (0 turns it off) on the loss weighted by ``tta_pen``, ``tta_spen``,
    ``tta_joint`` and ``tta_cont`` (Table 3's ω, ``TTAParams``) towards anchors
    ``tta_anchors`` (one of ``TTA_ANCHORS``), the joints stepping ``tta_joint_step`` times as far,
    or on the seed's energy with the candidates nearest the anchors as contacts (``tta_objective``,
    one of ``TTA_OBJECTIVES``), each hand first pulled back ``tta_retreat_m`` along its approach and
    opened by ``tta_open_hand``, its contacts chosen by ``tta_contacts`` over ``tta_restarts`` draws
    (``TTAParams``);
    ``batch_size`` candidates are drawn per seeded block. ``guide`` (one of ``GUIDES``) moves each
    reverse step's x̂_0 down the energy's gradient by ``guide_scale`` (latent units per unit of energy)
    from the reverse step ``guide_from`` on (0: every step; ``ugg.gen.guidance``); the discriminator's
    term (``guide`` disc or both) is weighted ``guide_disc_weight``, and ``guide_disc`` is the weights
    hash of the discriminator that guides (the shipped one; set by the generator, not by a spec).
    """

    checkpoint: str
    sampler: str = "ddim"
    steps: int = DEFAULT_STEPS["ddim"]
    eta: float = 0.0
    tta_steps: int = DEFAULT_TTA.steps
    tta_learning_rate: float = DEFAULT_TTA.learning_rate
    tta_pen: float = DEFAULT_TTA.pen
    tta_spen: float = DEFAULT_TTA.spen
    tta_joint: float = DEFAULT_TTA.joint
    tta_cont: float = DEFAULT_TTA.cont
    tta_anchors: str = "mesh"
    tta_joint_step: float = DEFAULT_TTA.joint_step
    tta_objective: str = DEFAULT_TTA.objective
    tta_retreat_m: float = DEFAULT_TTA.retreat_m
    tta_open_hand: float = DEFAULT_TTA.open_hand
    tta_contacts: str = DEFAULT_TTA.contacts
    tta_restarts: int = DEFAULT_TTA.restarts
    batch_size: int = 32
    guide: str = "none"
    guide_scale: float = 0.01
    guide_from: int = 0
    guide_disc_weight: float = 1.0
    guide_disc: str = ""

    def __post_init__(self) -> None:
        self.tta()  # TTAParams checks its own fields (objective, contacts, restarts, pull-back)
        if self.tta_anchors not in TTA_ANCHORS:
            raise BadInput(f"tta_anchors must be one of {', '.join(TTA_ANCHORS)}, got {self.tta_anchors!r}")
        if self.guide not in GUIDES:
            raise BadInput(f"guide must be one of {', '.join(GUIDES)}, got {self.guide!r}")
        if self.guide_scale < 0 or self.guide_disc_weight < 0 or not 0 <= self.guide_from < self.steps:
            raise BadInput(f"guide_scale must be >= 0 and guide_from in 0..steps-1, got {self.guide_scale}, {self.guide_from}")
        if self.sampler not in SAMPLERS:
            raise BadInput(f"sampler must be one of {', '.join(SAMPLERS)}, got {self.sampler!r}")
        weights = (self.tta_pen, self.tta_spen, self.tta_joint, self.tta_cont)
        if self.tta_joint_step <= 0:
            raise BadInput(f"tta_joint_step must be positive, got {self.tta_joint_step}")
        if self.steps < 1 or self.tta_steps < 0 or self.batch_size < 1 or not 0 <= self.eta <= 1 or min(weights) < 0:
            raise BadInput(f"invalid ugg params: {self}")

    def tta(self) -> TTAParams:
        """The adaptation's settings: each ``TTAParams`` field is the ``tta_``-prefixed one here."""
        return TTAParams(**{f.name: getattr(self, f"tta_{f.name}") for f in fields(TTAParams)})


def _block_generator(seed: int, block: int) -> torch.Generator:
    state = np.random.SeedSequence([seed, block]).generate_state(1, np.uint64)[0]
    return torch.Generator().manual_seed(int(state))


class UGGGenerator(Generator):
    """Grasps from a UGG checkpoint folder; ``num_threads`` torch threads (a resource, not a param)."""

    id = "ugg-v4"

    def __init__(self, directory: str | os.PathLike, *, num_threads: int = 1, **overrides):
        """Load ``directory`` (a ``ugg-generator`` checkpoint); ``overrides`` are ``UGGParams`` fields.

        Naming ``sampler`` without ``steps`` takes that sampler's default steps
        (``DEFAULT_STEPS``).
        """
        if num_threads < 1:
            raise BadInput(f"num_threads must be at least 1, got {num_threads}")
        if "checkpoint" in overrides or "guide_disc" in overrides:
            raise BadInput("the checkpoint and guide_disc hashes come from their folders, they cannot be overridden")
        if "sampler" in overrides and "steps" not in overrides:
            overrides["steps"] = DEFAULT_STEPS.get(overrides["sampler"], 1)
        self.model: UGGModel = load_generator(directory)
        self.directory = str(directory)
        #: The checkpoint's hand: every grasp drawn here is that hand's.
        self.hand = self.model.codec.hand
        self.hand_id = self.hand.id
        self.discriminator = None
        if overrides.get("guide") in ("disc", "both"):
            from ugg.disc.model import load_discriminator
            from ugg.disc.shipped import SHIPPED_DISCRIMINATOR
            from ugg.hand.registry import describe_mismatch

            self.discriminator, disc_document = load_discriminator(SHIPPED_DISCRIMINATOR)
            mismatch = describe_mismatch("the shipped discriminator", disc_document["config"].get("hand"), self.hand)
            if mismatch:
                raise BadInput(f"guide={overrides['guide']} scores with the shipped discriminator, but {mismatch}")
            overrides["guide_disc"] = disc_document["weights_sha256"]
        self.params = UGGParams(checkpoint=self.model.weights_sha256, **overrides)
        # The manifest's and grasp id's record of which weights drew the candidates.
        self.checkpoint_sha256 = self.model.weights_sha256
        self.num_threads = num_threads

    # -------------------------------------------------------------- the three modes, in metres

    def _condition(self, batch: int, object_global=None, object_local=None, hand=None) -> Modalities:
        c = self.model.config
        points, local_dim = c.object_vae.points, c.object_vae.local_dim
        return Modalities(
            object_global if object_global is not None else torch.zeros(batch, c.object_vae.global_dim),
            object_local if object_local is not None else torch.zeros(batch, points, local_dim),
            hand if hand is not None else torch.zeros(batch, c.denoiser.hand_dim),
            torch.zeros(batch, c.denoiser.anchors, 3),
        )

    def _sample(self, mode: str, condition: Modalities, generator: torch.Generator,
                guide_points: torch.Tensor | None = None, guide_normals: torch.Tensor | None = None) -> Modalities:
        """The reverse process of ``mode``; guided (``params.guide``) when ``guide_points`` (the object's
        points, metres) are given, and their ``guide_normals`` where the discriminator guides."""
        from ugg.gen.geometry import EstimateGeometry

        scheduler = make_scheduler(self.model.config.schedule, self.params.sampler)
        geometry = EstimateGeometry(self.model.codec, scheduler) if self.model.config.denoiser.hand_geometry else None
        guidance = None
        params = self.params
        if guide_points is not None and params.guide != "none":
            from ugg.gen.guidance import DiscriminatorGuidance, EnergyGuidance

            scheduler.set_timesteps(params.steps)
            first_index = int(scheduler.timesteps[params.guide_from])
            if params.guide == "energy":
                guidance = EnergyGuidance(self.model.codec, guide_points, params.tta(), params.guide_scale, first_index)
            else:
                if guide_normals is None:
                    raise BadInput(f"guide={params.guide} scores grasps with the discriminator: pass the object's normals")
                guidance = DiscriminatorGuidance(self.model.codec, guide_points, guide_normals, params.tta(),
                                                 params.guide_scale, self.discriminator, params.guide_disc_weight,
                                                 with_energy=params.guide == "both", first_index=first_index)
        return sample(
            self.model.denoiser, scheduler, mode, condition, generator, steps=self.params.steps, eta=self.params.eta,
            geometry=geometry, guidance=guidance,
        )

    def grasps(self, points: torch.Tensor, generator: torch.Generator, batch: int, tta: bool = True,
               mesh: tuple[np.ndarray, np.ndarray] | None = None, normals: torch.Tensor | None = None):
        """Grasp mode for one object's points (N, 3): (poses (batch, pose_dim), anchors (batch, N_c, 3)), metres,
        adapted by TTA when ``tta`` and ``tta_steps`` > 0. ``mesh`` (vertices, faces) in the same
        frame is the surface ``tta_anchors="mesh"`` moves the anchors to; TTA refuses to run without it.
        ``normals`` (N, 3), the outward normals at ``points``, are needed where the discriminator guides."""
        codec = self.model.codec
        object_global, object_local = codec.encode_object(points[None])
        condition = self._condition(batch, object_global.expand(batch, -1), object_local.expand(batch, -1, -1))
        x = self._sample("grasp", condition, generator, guide_points=points, guide_normals=normals)
        poses, anchors = codec.decode_hand(x.hand), codec.decode_anchors(x.anchors)
        if tta and self.params.tta_steps > 0:
            if self.params.tta_anchors == "mesh":
                if mesh is None:
                    raise BadInput("tta_anchors=mesh moves the anchors onto the object's mesh: pass mesh=(vertices, faces)")
                anchors = closest_on_mesh(anchors, *mesh)
            poses = adapt(self.hand, poses, points, anchors, self.params.tta(), normals=normals, generator=generator)
            if self.params.tta_contacts == "random":
                # TTA chose its own contacts, so the anchors recorded are the seed's: the points it touches.
                stream = np.random.default_rng(int(torch.randint(2**62, (1,), generator=generator)))
                anchors = torch.as_tensor(contact_anchors(self.hand, poses, points, SeedParams().anchor_eta_m, stream))
        return poses, anchors

    def objects(self, poses: torch.Tensor, generator: torch.Generator):
        """Object mode for hands (B, pose_dim): (object points (B, N, 3), anchors (B, N_c, 3)), metres."""
        codec = self.model.codec
        x = self._sample("object", self._condition(poses.shape[0], hand=codec.encode_hand(poses)), generator)
        return codec.decode_object(x.object_global, x.object_local), codec.decode_anchors(x.anchors)

    def joint(self, batch: int, generator: torch.Generator):
        """Joint mode: (object points (B, N, 3), poses (B, pose_dim), anchors (B, N_c, 3)), metres, no TTA."""
        codec = self.model.codec
        x = self._sample("joint", self._condition(batch), generator)
        points = codec.decode_object(x.object_global, x.object_local)
        return points, codec.decode_hand(x.hand), codec.decode_anchors(x.anchors)

    # -------------------------------------------------------------- the Generator contract

    def sample(self, obj: ObjectInstance, n: int, seed: int) -> Candidates:
        """``n`` grasps of ``obj`` with their generated contact anchors (see the module docstring)."""
        if n < 0 or seed < 0:
            raise BadInput(f"n and seed must be non-negative, got n={n}, seed={seed}")
        size = self.params.batch_size
        poses, anchors = [np.zeros((0, self.hand.pose_dim), np.float32)], [np.zeros((0, N_CONTACTS, 3), np.float32)]
        with torch_threads(self.num_threads):
            points = torch.tensor(obj.points, dtype=torch.float32)  # a copy: catalogue arrays are read-only
            normals = torch.tensor(obj.normals, dtype=torch.float32)
            for block, start in enumerate(range(0, n, size)):
                count = min(size, n - start)
                pose, anchor = self.grasps(points, _block_generator(seed, block), count, mesh=(obj.vertices, obj.faces),
                                           normals=normals)
                poses.append(pose.numpy().astype(np.float32))
                anchors.append(anchor.numpy().astype(np.float32))
        return Candidates(hand_poses=np.concatenate(poses), contact_anchors=np.concatenate(anchors))
