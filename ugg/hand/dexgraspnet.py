"""Reader for DexGraspNet grasp files (``dataset/<object code>.npy``).

A file is a pickled numpy object array of dicts, one per grasp: ``scale`` (the
object is its normalised mesh times this) and ``qpos``, a dict of 28 floats:
``WRJTx WRJTy WRJTz`` (palm position, metres), ``WRJRx WRJRy WRJRz`` (palm
orientation, static xyz Euler angles) and the 22 ``robot0:XXJn`` joint angles.
DexGraspNet's hand root is the ``robot0:palm`` body, the root of this model, so
the grasps import without any offset.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ugg.conventions import POSE_DIM, POSE_JOINTS, POSE_ROT6D, POSE_TRANSLATION
from ugg.hand.description import JOINT_NAMES
from ugg.hand.rotations import euler_sxyz_to_matrix, matrix_to_rot6d

TRANSLATION_KEYS = ("WRJTx", "WRJTy", "WRJTz")
EULER_KEYS = ("WRJRx", "WRJRy", "WRJRz")


def read_dexgraspnet_grasps(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(poses (n, 31) float32, scales (n,) float64) of a DexGraspNet grasp file, in file order.

    The file is unpickled: read only files from a trusted source (the DexGraspNet release).
    """
    records = np.load(path, allow_pickle=True)
    qpos = [record["qpos"] for record in records]
    poses = np.empty((len(records), POSE_DIM), dtype=np.float64)
    poses[:, POSE_TRANSLATION] = [[q[key] for key in TRANSLATION_KEYS] for q in qpos]
    rotation = euler_sxyz_to_matrix(np.array([[q[key] for key in EULER_KEYS] for q in qpos]).reshape(-1, 3))
    poses[:, POSE_ROT6D] = matrix_to_rot6d(rotation)
    poses[:, POSE_JOINTS] = [[q[name] for name in JOINT_NAMES] for q in qpos]
    scales = np.array([float(record["scale"]) for record in records], dtype=np.float64)
    return poses.astype(np.float32), scales
