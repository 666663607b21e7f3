"""Presets of the UGG generator: the sizes of its three networks and its noise schedule.

``tiny`` is for tests (trains in seconds), ``cpu`` the default (trains usefully
on a 2-core CPU within about an hour; its fp16 checkpoint is a few MiB),
``paper`` the paper's Table 3 sizes (d = 512, depth 12). All three share the
hand VAE of the paper and the schedule T = 200, β 0.001 .. 0.02 "increasing
quadratically" (diffusers' ``scaled_linear``: β_t = (√β_1 + (√β_T − √β_1) t/(T−1))²).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from ugg.gen.denoiser import DenoiserConfig
from ugg.gen.hand_vae import HandVAEConfig
from ugg.gen.object_vae import ObjectVAEConfig


@dataclass(frozen=True)
class ScheduleConfig:
    """The forward process, as diffusers' schedulers take it (Table 3)."""

    num_train_timesteps: int = 200
    beta_start: float = 0.001
    beta_end: float = 0.02
    beta_schedule: str = "scaled_linear"
    #: What the denoiser outputs, in diffusers' terms ("epsilon", "v_prediction" or "sample").
    #: Algorithm 1 predicts ε, but an ε-predictor must carry x_t through to its output exactly
    #: and amplify x_t − √ᾱ x_0 by 1/√(1−ᾱ) (33× at t = 1); at the tiny preset's width that
    #: left every timestep at ε error ≈ 0.2 and samples as far from the 8 training grasps of the
    #: overfit test as those are from each other. Predicting x_0 ("sample") passes it with DDPM and
    #: DDIM alike (median 0.17 against a 0.72 bound; "v_prediction" 0.41 / 0.85).
    prediction_type: str = "sample"

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class GeneratorConfig:
    """Everything that fixes the generator's networks: one preset."""

    preset: str
    hand_vae: HandVAEConfig = field(default_factory=HandVAEConfig)
    object_vae: ObjectVAEConfig = field(default_factory=ObjectVAEConfig)
    denoiser: DenoiserConfig = field(default_factory=DenoiserConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)

    def to_dict(self) -> dict:
        return {
            "preset": self.preset,
            "hand_vae": self.hand_vae.to_dict(),
            "object_vae": self.object_vae.to_dict(),
            "denoiser": self.denoiser.to_dict(),
            "schedule": self.schedule.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> GeneratorConfig:
        """The config ``to_dict`` wrote; unknown or missing keys raise ``TypeError``/``KeyError``."""
        return cls(
            preset=str(data["preset"]),
            hand_vae=HandVAEConfig(**data["hand_vae"]),
            object_vae=ObjectVAEConfig(**data["object_vae"]),
            denoiser=DenoiserConfig(**data["denoiser"]),
            # Checkpoints from before prediction_type existed were trained to predict ε.
            schedule=ScheduleConfig(**{"prediction_type": "epsilon", **data["schedule"]}),
        )


PRESETS: dict[str, GeneratorConfig] = {
    "tiny": GeneratorConfig(
        preset="tiny",
        object_vae=ObjectVAEConfig(hidden=16),
        denoiser=DenoiserConfig(width=64, depth=2, heads=4, local_tokens=16, group_size=16),
    ),
    "cpu": GeneratorConfig(
        preset="cpu",
        object_vae=ObjectVAEConfig(hidden=64),
        denoiser=DenoiserConfig(width=128, depth=6, heads=4, local_tokens=32, group_size=32),
    ),
    "paper": GeneratorConfig(
        preset="paper",
        object_vae=ObjectVAEConfig(hidden=128),
        denoiser=DenoiserConfig(width=512, depth=12, heads=8, local_tokens=128, group_size=32),
    ),
}


def preset(name: str) -> GeneratorConfig:
    """The named preset; ``ValueError`` naming the known ones otherwise."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
    return PRESETS[name]
