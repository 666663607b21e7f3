"""Presets of the UGG generator: the sizes of its three networks and its noise schedule.

``tiny`` is for tests (trains in seconds), ``cpu`` the default (trains usefully
on a 2-core CPU within about an hour; its fp16 checkpoint is a few MiB),
``paper`` the paper's Table 3 sizes (d = 512, depth 12). All three share the
hand VAE of the paper and the schedule T = 200, β 0.001 .. 0.02 "increasing
quadratically" (diffusers' ``scaled_linear``: β_t = (√β_1 + (√β_T − √β_1) t/(T−1))²).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

from ugg.errors import BadInput
from ugg.gen.denoiser import DenoiserConfig
from ugg.gen.hand_vae import HandVAEConfig
from ugg.gen.object_vae import ObjectVAEConfig

#: The hand of a stored config without one: every checkpoint before hands were recorded was the ShadowHand's.
_HAND_BEFORE_RECORDING = "shadow"


def _registered_hand(hand_id: str):
    from ugg.hand.registry import get_hand

    return get_hand(hand_id)


@dataclass(frozen=True)
class ScheduleConfig:
    """The forward process, as diffusers' schedulers take it (Table 3)."""

    num_train_timesteps: int = 200
    beta_start: float = 0.001
    beta_end: float = 0.02
    beta_schedule: str = "scaled_linear"
    #: What the denoiser outputs, in diffusers' terms ("epsilon", "v_prediction" or "sample").
    #: Algorithm 1 predicts ε; the overfit test (tests/gen/test_overfit.py) fails with it and
    #: passes predicting x_0 ("sample": median 0.17 against a 0.72 bound; "v_prediction" 0.41 /
    #: 0.85). The reason is the loss weighting, not the output: the ε objective is the x_0 error
    #: weighted by the SNR, which starves the high-noise steps where a grasp is chosen. An x_0
    #: output trained with the ε objective's SNR weighting fails the overfit test just as ε does
    #: (0.72 / 0.76), while x_0 with min-SNR-5 weighting passes (0.073 / 0.080; issue 29's review).
    #: This module's objective is the unweighted x_0 error.
    prediction_type: str = "sample"
    #: diffusers' zero terminal SNR (Lin et al. 2024): β rescaled so that ᾱ_T = 0. Table 3's schedule
    #: keeps ᾱ_T = 0.181 (46 % of the signal's amplitude), so sampling from N(0, I) starts where
    #: training never was. False for every checkpoint written before the field existed.
    rescale_betas_zero_snr: bool = False
    #: diffusers' spacing of the sampler's steps: "leading" (DDIM-20 starts at t = 190, ᾱ = 0.216)
    #: or "trailing" (it starts at t = T).
    timestep_spacing: str = "leading"

    def to_dict(self) -> dict:
        return asdict(self)


#: How the fingers enter the diffusion model: through the hand VAE's 64-d code (the paper, §3.1) or
#: as the hand's joint angles themselves, normalised by their limits (the paper's Table 2 shows the encoder
#: does not raise success; the shipped VAE's round trip loses 0.09-0.11 rad a joint on average).
HAND_REPRESENTATIONS = ("vae", "joints")
#: How each latent part is brought to unit scale before diffusion (``ugg.gen.codec.LatentStatistics``):
#: one standard deviation pooled over all entries of a part and no mean (as Stable Diffusion scales
#: its VAE latents), or the mean and standard deviation of every dimension. Pooled, the object's
#: global code varied by 0.054 per dimension across clouds while its per-dimension means spread by
#: 1.03, so the denoiser saw it as nearly a constant (issue 29's review).
LATENT_NORMALIZATIONS = ("pooled", "per-dimension")


@dataclass(frozen=True)
class GeneratorConfig:
    """Everything that fixes the generator's networks: one preset.

    A key missing from a stored config means what the code did before the key existed (the
    dataclass defaults below), so every earlier checkpoint loads and samples as it did.
    """

    preset: str
    #: The registered hand (``ugg.hand.registry``) whose grasps the networks are sized for and learn.
    hand: str = _HAND_BEFORE_RECORDING
    hand_representation: str = "vae"
    latent_normalization: str = "pooled"
    hand_vae: HandVAEConfig = field(default_factory=HandVAEConfig)
    object_vae: ObjectVAEConfig = field(default_factory=ObjectVAEConfig)
    denoiser: DenoiserConfig = field(default_factory=DenoiserConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)

    def __post_init__(self) -> None:
        if self.hand_representation not in HAND_REPRESENTATIONS:
            raise BadInput(f"hand_representation must be one of {', '.join(HAND_REPRESENTATIONS)}, "
                             f"got {self.hand_representation!r}")
        if self.latent_normalization not in LATENT_NORMALIZATIONS:
            raise BadInput(f"latent_normalization must be one of {', '.join(LATENT_NORMALIZATIONS)}, "
                             f"got {self.latent_normalization!r}")
        joints = self.hand_representation == "joints"
        n_joints = _registered_hand(self.hand).n_joints
        if self.hand_vae.joints != n_joints:
            raise BadInput(f"the hand VAE takes {self.hand_vae.joints} joints, hand {self.hand!r} has {n_joints}")
        expected = n_joints if joints else self.hand_vae.latent
        if self.denoiser.hand_latent != expected:
            raise BadInput(f"the denoiser's hand code is {self.denoiser.hand_latent} wide, "
                             f"hand_representation {self.hand_representation!r} gives {expected}")
        if self.denoiser.hand_geometry and not joints:
            raise BadInput("hand_geometry places the hand's keypoints from its joints: it needs hand_representation 'joints'")

    @property
    def uses_hand_vae(self) -> bool:
        return self.hand_representation == "vae"

    def to_dict(self) -> dict:
        return {
            "preset": self.preset,
            "hand": _registered_hand(self.hand).identity,
            "hand_representation": self.hand_representation,
            "latent_normalization": self.latent_normalization,
            "hand_vae": self.hand_vae.to_dict(),
            "object_vae": self.object_vae.to_dict(),
            "denoiser": self.denoiser.to_dict(),
            "schedule": self.schedule.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> GeneratorConfig:
        """The config ``to_dict`` wrote; unknown or missing keys raise ``TypeError``/``KeyError``, a hand
        whose MJCF digest is not the registered one's ``ValueError`` naming both."""
        from ugg.hand.registry import describe_mismatch

        recorded = data.get("hand")
        hand_id = str((recorded or {}).get("id", _HAND_BEFORE_RECORDING))
        mismatch = describe_mismatch("the generator", recorded, _registered_hand(hand_id))
        if mismatch:
            raise BadInput(mismatch)
        return cls(
            preset=str(data["preset"]),
            hand=hand_id,
            hand_representation=str(data.get("hand_representation", "vae")),
            latent_normalization=str(data.get("latent_normalization", "pooled")),
            hand_vae=HandVAEConfig(**data["hand_vae"]),
            object_vae=ObjectVAEConfig(**data["object_vae"]),
            denoiser=DenoiserConfig(**data["denoiser"]),
            # Checkpoints from before prediction_type existed were trained to predict ε.
            schedule=ScheduleConfig(**{"prediction_type": "epsilon", **data["schedule"]}),
        )


def _grasp_first(name: str, *, object_hidden: int, width: int, depth: int, group_size: int) -> GeneratorConfig:
    """A grasp-first preset (issue 29): the joints themselves instead of the hand VAE, per-dimension latent
    statistics, the hand's keypoints and the object's size as tokens, 16 object tokens, zero terminal SNR
    with trailing steps; only the sizes differ between them."""
    return GeneratorConfig(
        preset=name,
        hand_representation="joints",
        latent_normalization="per-dimension",
        object_vae=ObjectVAEConfig(hidden=object_hidden),
        denoiser=DenoiserConfig(width=width, depth=depth, heads=4, local_tokens=16, group_size=group_size,
                                hand_latent=HandVAEConfig().joints, hand_geometry=True),
        schedule=ScheduleConfig(rescale_betas_zero_snr=True, timestep_spacing="trailing"),
    )


PRESETS: dict[str, GeneratorConfig] = {
    "tiny": GeneratorConfig(
        preset="tiny",
        object_vae=ObjectVAEConfig(hidden=16),
        denoiser=DenoiserConfig(width=64, depth=2, heads=4, local_tokens=16, group_size=16),
    ),
    "tiny-v2": _grasp_first("tiny-v2", object_hidden=16, width=64, depth=2, group_size=16),
    "cpu": GeneratorConfig(
        preset="cpu",
        object_vae=ObjectVAEConfig(hidden=64),
        denoiser=DenoiserConfig(width=128, depth=6, heads=4, local_tokens=32, group_size=32),
    ),
    "cpu-v2": _grasp_first("cpu-v2", object_hidden=64, width=128, depth=6, group_size=32),
    "paper": GeneratorConfig(
        preset="paper",
        object_vae=ObjectVAEConfig(hidden=128),
        denoiser=DenoiserConfig(width=512, depth=12, heads=8, local_tokens=128, group_size=32),
    ),
}


def preset(name: str, hand: str = _HAND_BEFORE_RECORDING) -> GeneratorConfig:
    """The named preset sized for the registered hand ``hand`` (the presets above are the ShadowHand's:
    the hand VAE's input and, with the joints as the hand code, the denoiser's hand width follow the
    hand's joints; nothing else changes); ``ValueError`` naming the known presets otherwise."""
    if name not in PRESETS:
        raise BadInput(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
    config = PRESETS[name]
    if hand == config.hand:
        return config
    n_joints = _registered_hand(hand).n_joints
    hand_latent = n_joints if config.hand_representation == "joints" else config.denoiser.hand_latent
    return replace(config, hand=hand, hand_vae=replace(config.hand_vae, joints=n_joints),
                   denoiser=replace(config.denoiser, hand_latent=hand_latent))
