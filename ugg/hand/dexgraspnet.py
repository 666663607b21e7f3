"""Reader for DexGraspNet grasp files (``dataset/<object code>.npy``).

A file is a pickled numpy object array of dicts, one per grasp: ``scale`` (the
object is its normalised mesh times this) and ``qpos``, a dict of 28 floats:
``WRJTx WRJTy WRJTz`` (palm position, metres), ``WRJRx WRJRy WRJRz`` (palm
orientation, static xyz Euler angles) and the 22 ``robot0:XXJn`` joint angles.
DexGraspNet's hand root is the ``robot0:palm`` body, the root of this model, so
the grasps import without any offset.
"""

from __future__ import annotations

import importlib
import pickle
from pathlib import Path

import numpy as np

from ugg.conventions import POSE_JOINTS, POSE_ROT6D, POSE_TRANSLATION
from ugg.errors import BadInput
from ugg.hand.rotations import euler_sxyz_to_matrix, matrix_to_rot6d

TRANSLATION_KEYS = ("WRJTx", "WRJTy", "WRJTz")
EULER_KEYS = ("WRJRx", "WRJRy", "WRJRz")


#: The only globals a DexGraspNet record file may name: numpy's array and scalar rebuilding.
_ALLOWED_GLOBALS = frozenset(
    (module, name)
    for module in ("numpy.core.multiarray", "numpy._core.multiarray")
    for name in ("_reconstruct", "scalar")
) | {("numpy", "dtype"), ("numpy", "ndarray")}


class _RecordUnpickler(pickle.Unpickler):
    """Unpickles plain data and numpy arrays only: any other global (a callable an attacker could
    name) is refused, so reading a file we did not write cannot run code."""

    def __init__(self, file, source: str):
        super().__init__(file)
        self.source = source

    def find_class(self, module: str, name: str):
        if (module, name) not in _ALLOWED_GLOBALS:
            raise pickle.UnpicklingError(f"{self.source}: refuses to load {module}.{name} (not a numpy array or scalar)")
        if module.startswith("numpy.core"):  # numpy 2 moved numpy.core to numpy._core
            module = "numpy._core" + module[len("numpy.core"):]
        return getattr(importlib.import_module(module), name)


def load_dexgraspnet_records(path: str | Path) -> np.ndarray:
    """The record array of a DexGraspNet ``.npy`` file, unpickled with only numpy's globals allowed.

    Raises ``ValueError`` naming the file when it is not such a file.
    """
    from numpy.lib import format as npy

    with open(path, "rb") as handle:
        try:
            version = npy.read_magic(handle)
            _shape, _fortran, dtype = (npy.read_array_header_1_0 if version == (1, 0) else npy.read_array_header_2_0)(handle)
        except ValueError as exc:
            raise BadInput(f"{path}: not a .npy file ({exc})") from None
        if dtype != np.dtype(object):
            raise BadInput(f"{path}: expected DexGraspNet records (an object array), got dtype {dtype}")
        try:
            records = _RecordUnpickler(handle, str(path)).load()
        except (pickle.UnpicklingError, EOFError, AttributeError, TypeError) as exc:
            raise BadInput(f"{path}: unreadable records ({exc})") from None
    if not isinstance(records, np.ndarray) or not all(isinstance(r, dict) and "qpos" in r and "scale" in r for r in records):
        raise BadInput(f"{path}: expected an array of dicts with 'qpos' and 'scale'")
    return records


def read_dexgraspnet_grasps(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(ShadowHand poses (n, 31) float32, scales (n,) float64) of a DexGraspNet grasp file, in file order.

    DexGraspNet's grasps are ShadowHand grasps: the pose is in the ``shadow`` hand's layout.

    The file is read by :func:`load_dexgraspnet_records`, which unpickles numpy arrays and plain
    data only, so an untrusted file cannot run code.
    """
    from ugg.hand.registry import get_hand

    hand = get_hand("shadow")
    records = load_dexgraspnet_records(path)
    qpos = [record["qpos"] for record in records]
    poses = np.empty((len(records), hand.pose_dim), dtype=np.float64)
    poses[:, POSE_TRANSLATION] = [[q[key] for key in TRANSLATION_KEYS] for q in qpos]
    rotation = euler_sxyz_to_matrix(np.array([[q[key] for key in EULER_KEYS] for q in qpos]).reshape(-1, 3))
    poses[:, POSE_ROT6D] = matrix_to_rot6d(rotation)
    poses[:, POSE_JOINTS] = [[q[name] for name in hand.joint_names] for q in qpos]
    scales = np.array([float(record["scale"]) for record in records], dtype=np.float64)
    return poses.astype(np.float32), scales
