"""A trained UGG generator as one object: its config, the two VAEs and the denoiser, loaded from a checkpoint."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from ugg.gen.codec import LatentCodec, LatentScales, LatentStatistics
from ugg.gen.config import GeneratorConfig
from ugg.gen.denoiser import UViTDenoiser
from ugg.hand.registry import get_hand
from ugg.models.checkpoint import CheckpointError, load_checkpoint, save_checkpoint

GENERATOR_KIND = "ugg-generator"
#: Keys of a generator checkpoint's ``config`` that are not ``GeneratorConfig`` fields: where its VAEs
#: came from and the latent statistics (``latent_scales`` before per-dimension statistics).
NOT_NETWORK_CONFIG = ("vae_sources", "latent_scales", "latent_statistics")


@dataclass
class UGGModel:
    """The networks of one generator checkpoint, in eval mode, float32."""

    config: GeneratorConfig
    codec: LatentCodec
    denoiser: UViTDenoiser
    document: dict[str, Any]

    @property
    def weights_sha256(self) -> str:
        return str(self.document["weights_sha256"])


def load_generator(directory: str | os.PathLike) -> UGGModel:
    """Load a ``ugg-generator`` checkpoint folder (``ugg.models.checkpoint`` checks kind, layout and hash).

    fp16 weights are cast to float32. A config or tensor set that does not fit
    the networks raises ``CheckpointError`` naming the folder.
    """
    tensors, document = load_checkpoint(directory, GENERATOR_KIND)
    stored = document["config"]
    data = {key: value for key, value in stored.items() if key not in NOT_NETWORK_CONFIG}
    try:
        config = GeneratorConfig.from_dict(data)
        codec = LatentCodec(get_hand(config.hand), config.hand_vae if config.uses_hand_vae else None, config.object_vae)
        if "latent_statistics" in stored:
            codec.statistics = LatentStatistics.from_dict(stored["latent_statistics"])
        else:
            codec.statistics = LatentStatistics.from_scales(LatentScales(**stored.get("latent_scales", {})), codec.dims(),
                                                            codec.hand_code)
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(str(directory), f"config does not describe a UGG generator ({error})") from None
    denoiser = UViTDenoiser(config.denoiser, codec.hand)
    float32 = {name: value.float() if value.is_floating_point() else value for name, value in tensors.items()}
    modules = [("object_vae.", codec.object_vae), ("denoiser.", denoiser)]
    if codec.hand_vae is not None:
        modules.insert(0, ("hand_vae.", codec.hand_vae))
    try:
        for prefix, module in modules:
            module.load_state_dict({name[len(prefix) :]: value for name, value in float32.items() if name.startswith(prefix)})
    except RuntimeError as error:
        first_line = str(error).strip().splitlines()[0]
        raise CheckpointError(str(directory), f"weights do not fit the config's networks ({first_line})") from None
    return UGGModel(config, codec.eval(), denoiser.eval(), document)


def export_half(source: str | os.PathLike, target: str | os.PathLike, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write ``source``'s generator checkpoint to ``target`` with float tensors in fp16 (the shipped size).

    The config, metrics and digests are kept, ``precision`` says fp16, and
    ``extra`` keys (e.g. measured metrics of the fp16 model) are merged in.
    """
    tensors, document = load_checkpoint(source, GENERATOR_KIND)
    half = {name: value.half() if value.is_floating_point() else value for name, value in tensors.items()}
    kept = {key: value for key, value in document.items() if key not in ("schema_version", "weights_sha256")}
    kept["precision"] = "fp16"
    kept["exported_from"] = document["weights_sha256"]
    kept.update(extra or {})
    return save_checkpoint(target, half, kept)
