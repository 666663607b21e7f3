"""An object at one scale, as the generators and trial backends receive it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ugg.errors import BadInput


@dataclass(frozen=True, eq=False)
class ObjectInstance:
    """One catalogued object at one scale, everything in the scaled object frame (metres).

    ``vertices``/``faces`` are the whole normalised mesh times ``scale``;
    ``parts`` are its convex pieces (CoACD, the source's own pieces, or the
    convex-hull fallback), also scaled; ``points``/``normals`` are the seeded
    surface samples of the catalogue (``N_POINTS`` of them).
    """

    object_id: str
    name: str
    scale: float
    vertices: np.ndarray
    faces: np.ndarray
    parts: tuple[tuple[np.ndarray, np.ndarray], ...]
    points: np.ndarray
    normals: np.ndarray

    def __post_init__(self) -> None:
        if self.points.shape != self.normals.shape or self.points.ndim != 2 or self.points.shape[1] != 3:
            raise BadInput(f"{self.object_id}: points and normals must both be (N, 3)")
        if not self.parts:
            raise BadInput(f"{self.object_id}: no convex parts")
