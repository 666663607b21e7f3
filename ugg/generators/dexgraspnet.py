"""Replay of a DexGraspNet grasp folder as a generator (``dexgraspnet:DIR``).

``DIR/<code>.npy`` holds DexGraspNet's records for the object ``<code>``: a
pickled object array of dicts with ``scale`` and ``qpos`` (see the reader in
``ugg.hand``). The grasps are expressed in DexGraspNet's object frame (its
normalised mesh times ``scale``), so the object a grasp is labelled on must be
that mesh at that scale, not re-centred.

The records fix the scales and the grasp count: the pipeline asks
``scales_for(name)`` and labels ``grasps_for(name, scale)`` once each; the
requested scales and candidate counts do not apply.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ugg.errors import BadInput, UnknownName
from ugg.generators.base import Candidates, Generator
from ugg.objects.instance import ObjectInstance

#: Recorded scales are float32 values stored as float64 (0.05999999542…): a
#: requested scale matches a recorded one within this relative tolerance.
_SCALE_RTOL = 1e-5


@dataclass(frozen=True)
class ReplayParams:
    """Where the records are read from."""

    directory: str


class DexGraspNetReplay(Generator):
    """The recorded grasps of every object with a ``<code>.npy`` record in ``directory``."""

    id = "dexgraspnet-replay-v1"
    #: Records per draw: a draw is a slice of the record, so this only sets how finely shards can be cut.
    replay_block_size = 64

    def __init__(self, directory: str | Path):
        folder = Path(directory)
        if not folder.is_dir():
            raise FileNotFoundError(f"DexGraspNet grasp folder {folder} does not exist")
        self.params = ReplayParams(directory=str(folder))
        self._files = {path.stem: path for path in sorted(folder.glob("*.npy"))}
        if not self._files:
            raise FileNotFoundError(f"no <code>.npy grasp records in {folder}")
        self._loaded: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def block_size(self) -> int:
        return self.replay_block_size

    @property
    def codes(self) -> tuple[str, ...]:
        """The object codes with a record, sorted."""
        return tuple(self._files)

    def code_for(self, obj_name: str) -> str | None:
        """The record an object name refers to: the code itself, or the one code the name contains
        (a source name such as ``dexgraspnet/<code>``); ``None`` if there is none."""
        if obj_name in self._files:
            return obj_name
        contained = [code for code in self._files if code in obj_name]
        if len(contained) > 1:
            raise BadInput(f"object name {obj_name!r} matches several records: {contained}")
        return contained[0] if contained else None

    def scales_for(self, obj_name: str) -> tuple[float, ...]:
        """The distinct recorded scales of an object, ascending, as recorded."""
        _, scales = self._records(obj_name)
        return tuple(float(s) for s in np.unique(scales))

    def grasps_for(self, obj_name: str, scale: float) -> Candidates:
        """The recorded grasps of an object at one recorded scale, in file order, without anchors."""
        poses, scales = self._records(obj_name)
        chosen = np.isclose(scales, scale, rtol=_SCALE_RTOL, atol=0.0)
        if not chosen.any():
            raise UnknownName(f"{obj_name!r} has no grasps at scale {scale}; recorded: {self.scales_for(obj_name)}")
        return Candidates(hand_poses=poses[chosen], contact_anchors=None)

    def sample(self, obj: ObjectInstance, n: int, seed: int) -> Candidates:
        """The recorded grasps at ``obj.scale``: ``n`` and ``seed`` are ignored (the record decides)."""
        return self.grasps_for(obj.name, obj.scale)

    def sample_range(self, obj: ObjectInstance, first: int, count: int, seed: int) -> Candidates:
        """Recorded grasps ``first .. first + count - 1`` at ``obj.scale``, in file order."""
        recorded = self.grasps_for(obj.name, obj.scale)
        if first < 0 or first + count > len(recorded):
            raise IndexError(f"{obj.name!r} at scale {obj.scale}: grasps {first}..{first + count - 1} of {len(recorded)}")
        return Candidates(hand_poses=recorded.hand_poses[first : first + count], contact_anchors=None)

    def recorded_counts(self, obj_name: str) -> dict[float, int] | None:
        """Grasps per recorded scale (rounded to 6 digits, as the catalogue keys scales); empty if unrecorded."""
        if self.code_for(obj_name) is None:
            return {}
        _, scales = self._records(obj_name)
        values, counts = np.unique(scales, return_counts=True)
        return {round(float(v), 6): int(c) for v, c in zip(values, counts)}

    def _records(self, obj_name: str) -> tuple[np.ndarray, np.ndarray]:
        code = self.code_for(obj_name)
        if code is None:
            raise UnknownName(f"no DexGraspNet record for {obj_name!r} in {self.params.directory}")
        if code not in self._loaded:
            from ugg.hand.dexgraspnet import read_dexgraspnet_grasps

            self._loaded[code] = read_dexgraspnet_grasps(self._files[code])
        return self._loaded[code]
