"""Trial labels, columnar: one array per label column of the ``grasps`` table.

:class:`TrialLabels` is what a backend's ``run`` returns for ``n`` candidates.
Its arrays have the shapes and dtypes of the ``grasps`` schema, so the shard
writer copies them across; :meth:`TrialLabels.arrow_columns` builds the Arrow
columns (label columns plus ``backend``, ``protocol``, ``protocol_params``)
exactly as the schema types them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ugg.conventions import DIRECTIONS
from ugg.errors import BadInput

if TYPE_CHECKING:
    import pyarrow as pa

N_DIRECTIONS = len(DIRECTIONS)

#: ``status`` of a candidate whose trial ran to completion.
STATUS_OK = "ok"

#: The ``grasps`` columns a trial backend fills, in schema order.
LABEL_COLUMNS: tuple[str, ...] = (
    "backend",
    "protocol",
    "protocol_params",
    "squeezed_qpos",
    "dir_contact",
    "dir_held",
    "dir_displacement_m",
    "dir_rotation_deg",
    "max_penetration_m",
    "pen_sum_m",
    "success",
    "success_all6",
    "sim_time_s",
    "status",
)


@dataclass(frozen=True, eq=False)
class TrialLabels:
    """Labels of ``n`` candidates, row ``i`` for candidate ``i`` of the ``run`` call.

    Directions follow ``ugg.conventions.DIRECTIONS``. A candidate whose trial
    raised or went non-finite has ``status`` set to the reason (anything other
    than ``"ok"``), ``success``/``success_all6`` False, and NaN in the values it
    could not measure. ``sim_time_s`` is the wall time spent on the candidate
    (its share of a shared scene's stepping): it measures the machine, not the
    grasp, and is excluded from determinism checks.
    """

    backend: str
    protocol: str
    protocol_params: str
    squeezed_qpos: np.ndarray  # (n, J) float32, rad, the hand's joints
    dir_contact: np.ndarray  # (n, 6) bool
    dir_held: np.ndarray  # (n, 6) bool
    dir_displacement_m: np.ndarray  # (n, 6) float32
    dir_rotation_deg: np.ndarray  # (n, 6) float32
    max_penetration_m: np.ndarray  # (n,) float32
    pen_sum_m: np.ndarray  # (n,) float32
    success: np.ndarray  # (n,) bool
    success_all6: np.ndarray  # (n,) bool
    sim_time_s: np.ndarray  # (n,) float32
    status: tuple[str, ...]

    def __post_init__(self) -> None:
        n = len(self.status)
        expected = {
            "squeezed_qpos": ((n, self.squeezed_qpos.shape[1] if self.squeezed_qpos.ndim == 2 else -1), np.float32),
            "dir_contact": ((n, N_DIRECTIONS), np.bool_),
            "dir_held": ((n, N_DIRECTIONS), np.bool_),
            "dir_displacement_m": ((n, N_DIRECTIONS), np.float32),
            "dir_rotation_deg": ((n, N_DIRECTIONS), np.float32),
            "max_penetration_m": ((n,), np.float32),
            "pen_sum_m": ((n,), np.float32),
            "success": ((n,), np.bool_),
            "success_all6": ((n,), np.bool_),
            "sim_time_s": ((n,), np.float32),
        }
        for name, (shape, dtype) in expected.items():
            value = getattr(self, name)
            if value.shape != shape or value.dtype != dtype:
                raise BadInput(f"{name}: expected {shape} {np.dtype(dtype)}, got {value.shape} {value.dtype}")

    def __len__(self) -> int:
        return len(self.status)

    @property
    def ok(self) -> np.ndarray:
        """(n,) bool: the candidates whose trial completed."""
        return np.array([s == STATUS_OK for s in self.status], dtype=bool)

    def arrow_columns(self) -> dict[str, pa.Array]:
        """The ``LABEL_COLUMNS`` as Arrow arrays typed as in the ``grasps`` schema."""
        # Imported here: the trial registry (and so `label --help`) imports this module, pyarrow is for writing.
        import pyarrow as pa

        from schemas import GRASPS

        n = len(self)
        columns: dict[str, pa.Array] = {}
        for name in LABEL_COLUMNS:
            field_type = GRASPS.field(name).type
            value = getattr(self, name)
            if isinstance(value, str):
                columns[name] = pa.array([value] * n, field_type)
            elif isinstance(value, tuple):
                columns[name] = pa.array(list(value), field_type)
            elif value.ndim == 2:
                flat = pa.array(np.ascontiguousarray(value).reshape(-1), field_type.value_type)
                columns[name] = pa.FixedSizeListArray.from_arrays(flat, value.shape[1])
            else:
                columns[name] = pa.array(value, field_type)
        return columns
