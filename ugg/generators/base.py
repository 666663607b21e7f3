"""The contract every grasp generator keeps: candidates for one object at one scale.

A generator is deterministic given ``(object, n, seed)`` on one machine and
records what produced its rows: ``id`` (a versioned name such as ``seed-v1``;
the version changes whenever the same params could give different poses) and
``params`` (a frozen, JSON-serialisable dataclass, written into every shard row
as ``generator_params``). Everything is in the scaled object frame, metres.
"""

from __future__ import annotations

import abc
import dataclasses
import hashlib
import json
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ugg.conventions import N_CONTACTS, N_ROT6D, N_TRANSLATION
from ugg.errors import BadInput
from ugg.objects.instance import ObjectInstance


@dataclass(frozen=True, eq=False)
class Candidates:
    """Grasp candidates for one object at one scale.

    ``hand_poses``: float32 ``(n, hand.pose_dim)``, laid out as ``ugg.conventions``
    says (translation | rot6d | the hand's joints; the width is checked against the hand by its consumer). ``contact_anchors``: float32
    ``(n, N_CONTACTS, 3)`` object points the hand touches (DESIGN §3), or
    ``None`` when the generator has none (a replayed dataset).
    """

    hand_poses: np.ndarray
    contact_anchors: np.ndarray | None

    def __post_init__(self) -> None:
        poses = self.hand_poses
        if poses.dtype != np.float32 or poses.ndim != 2 or poses.shape[1] <= N_TRANSLATION + N_ROT6D:
            raise BadInput(f"hand_poses must be float32 (n, 9 + joints), got {poses.dtype} {poses.shape}")
        if not np.isfinite(poses).all():
            raise BadInput("hand_poses contain non-finite values")
        anchors = self.contact_anchors
        if anchors is not None:
            expected = (poses.shape[0], N_CONTACTS, 3)
            if anchors.dtype != np.float32 or anchors.shape != expected:
                raise BadInput(f"contact_anchors must be float32 {expected}, got {anchors.dtype} {anchors.shape}")
            if not np.isfinite(anchors).all():
                raise BadInput("contact_anchors contain non-finite values")

    def __len__(self) -> int:
        return int(self.hand_poses.shape[0])


@dataclass(frozen=True)
class GeneratorIdentity:
    """What a generator is and needs, as plain data: the driver records it and schedules with it
    without building the model (no weights loaded, no torch needed to read it).

    ``spec`` rebuilds the generator in a worker; ``id``, ``params_json`` and
    ``checkpoint_sha256`` say which candidates it gives; ``block_size`` is how
    many candidates one seeded draw holds (``workers.plan``); ``cpus`` and
    ``gpus`` are what one sampling worker holds (``gpus`` is used only where the
    cluster has GPUs).
    """

    spec: str
    id: str
    params_json: str
    checkpoint_sha256: str | None
    block_size: int
    cpus: float = 1.0
    gpus: float = 0.0
    #: True for a replay: its records, not the request, fix the scales and counts per object.
    decides_counts: bool = False
    #: The registry id of the hand whose candidates it gives (``ugg.hand.registry``).
    hand: str = "shadow"

    @property
    def key(self) -> str:
        """16 hex of sha256 over id, params, checkpoint and (for a hand other than the default one) the
        hand: equal keys, equal candidates. The ShadowHand's key is what it was before hands were a
        parameter, so its grasp ids are unchanged."""
        text = f"{self.id}\x1f{self.params_json}\x1f{self.checkpoint_sha256 or ''}"
        if self.hand != "shadow":
            text += f"\x1fhand={self.hand}"
        return hashlib.sha256(text.encode()).hexdigest()[:16]


class Generator(abc.ABC):
    """A source of grasp candidates; subclasses set ``id`` and ``params``."""

    #: Versioned generator name, recorded in the ``generator`` column.
    id: ClassVar[str]
    #: Frozen dataclass of every setting that changes the output.
    params: Any
    #: sha256 of the weights a generator loaded, or ``None`` for one without a checkpoint.
    checkpoint_sha256: str | None = None
    #: CPUs and GPUs one sampling worker holds (GPUs only where the cluster has them).
    cpus: ClassVar[float] = 1.0
    gpus: ClassVar[float] = 0.0
    #: The registry id of the hand whose candidates it gives; a generator of one hand sets it.
    hand_id: str = "shadow"

    @property
    def block_size(self) -> int:
        """Candidates per seeded draw. A draw of ``count <= block_size`` candidates is
        one call of ``sample_range``; the default is the ``batch_size`` param, else 32."""
        return int(getattr(self.params, "batch_size", 32))

    def identity(self, spec: str) -> GeneratorIdentity:
        """This generator as data (see :class:`GeneratorIdentity`); ``spec`` is how it was made."""
        return GeneratorIdentity(
            spec=spec, id=self.id, params_json=self.params_json(), checkpoint_sha256=self.checkpoint_sha256,
            block_size=self.block_size, cpus=self.cpus, gpus=self.gpus,
            decides_counts=self.recorded_counts.__func__ is not Generator.recorded_counts, hand=self.hand_id,
        )

    @abc.abstractmethod
    def sample(self, obj: ObjectInstance, n: int, seed: int) -> Candidates:
        """``n`` candidates for ``obj``; the same ``(obj, n, seed)`` gives the same bytes on one machine."""

    def sample_range(self, obj: ObjectInstance, first: int, count: int, seed: int) -> Candidates:
        """Candidates ``first .. first + count - 1`` of ``obj``: how the pipeline asks for one work item.

        A sampling generator draws ``count`` fresh candidates from ``seed`` (the
        pipeline derives a seed per draw, ``workers.plan``); a replay overrides
        this to slice its record.
        """
        return self.sample(obj, count, seed)

    def recorded_counts(self, obj_name: str) -> dict[float, int] | None:
        """For a replay, how many grasps it holds per recorded scale; ``None`` for a sampler.

        The pipeline labels a replay's grasps each once at its recorded scale,
        instead of the requested scales and candidate counts.
        """
        return None

    def params_dict(self) -> dict[str, Any]:
        """``params`` as plain JSON types (the manifest's ``generator_params``)."""
        return json.loads(self.params_json())

    def params_json(self) -> str:
        """``params`` as canonical JSON (the shard rows' ``generator_params``)."""
        return json.dumps(dataclasses.asdict(self.params), sort_keys=True, separators=(",", ":"))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.id}, {self.params_json()})"
