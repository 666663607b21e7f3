"""The object as the seed energy sees it: its surface samples and their outward normals.

Distances to the object are point-to-plane distances to the tangent plane of
the nearest surface sample. On the catalogue's 2048 samples that is exact on
flat patches and within a fraction of the sample spacing elsewhere, which is
enough to pull contact points onto the surface, and it needs no mesh query
inside the optimisation loop. The nearest sample comes from a k-d tree of the
samples (scipy's, built once per object, exact in float64 and deterministic);
the distance and its gradient are then tensor ops on that sample.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from scipy.spatial import cKDTree

from ugg.objects.instance import ObjectInstance


class SurfaceQuery(NamedTuple):
    """For query points (..., 3): ``distance`` (...) to the nearest sample's tangent
    plane, positive outside (metres), and that sample's outward unit ``normal`` (..., 3)."""

    distance: torch.Tensor
    normal: torch.Tensor


class ObjectSurface:
    """Surface samples (N, 3) and outward unit normals (N, 3) of one object, as tensors."""

    def __init__(self, points: torch.Tensor, normals: torch.Tensor):
        self.points = points
        self.normals = torch.nn.functional.normalize(normals, dim=-1)
        self._tree = cKDTree(points.detach().cpu().double().numpy())

    @classmethod
    def of(cls, obj: ObjectInstance, dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu") -> ObjectSurface:
        """The catalogue samples of ``obj`` (scaled object frame, metres)."""
        return cls(
            torch.tensor(obj.points, dtype=dtype, device=device),
            torch.tensor(obj.normals, dtype=dtype, device=device),
        )

    def query(self, x: torch.Tensor) -> SurfaceQuery:
        """Distance and normal at points ``x`` (B, K, 3); differentiable in ``x``."""
        # The nearest sample is a discrete choice: found without gradient, then
        # the distance is recomputed from it so the gradient is the plane's normal.
        query = x.detach().reshape(-1, 3).cpu().double().numpy()
        _, nearest = self._tree.query(query)
        nearest = torch.as_tensor(np.asarray(nearest, dtype=np.int64).reshape(x.shape[:-1]), device=x.device)
        anchor, normal = self.points[nearest], self.normals[nearest]
        return SurfaceQuery(((x - anchor) * normal).sum(-1), normal)
