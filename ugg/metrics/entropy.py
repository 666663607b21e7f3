"""Joint-angle entropy (DESIGN §7, the paper's appendix "Diversity").

Each of the 22 finger joints' range (the MJCF limits) is cut into 100 equal
bins; the grasps' angles of that joint fill a histogram whose entropy is taken
(natural log: nats; base 2: bits). The reported value is the mean and the
standard deviation of the 22 entropies. Angles outside the limits (DexGraspNet's
grasps exceed them by up to 0.58 rad) count in the nearest end bin, so every
grasp counts once per joint. The maximum is ln 100 = 4.61 nats (log2 100 = 6.64
bits), reached when the grasps spread evenly over a joint's whole range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ugg.errors import BadInput

#: Bins per joint range.
ENTROPY_BINS = 100


@dataclass(frozen=True)
class JointEntropy:
    """Per-joint entropies (22,) in nats, and their mean and standard deviation in nats and bits."""

    per_joint_nats: np.ndarray

    @property
    def mean_nats(self) -> float:
        return float(np.mean(self.per_joint_nats))

    @property
    def std_nats(self) -> float:
        return float(np.std(self.per_joint_nats))

    @property
    def mean_bits(self) -> float:
        return self.mean_nats / float(np.log(2.0))

    @property
    def std_bits(self) -> float:
        return self.std_nats / float(np.log(2.0))


def joint_angle_entropy(joints: np.ndarray, lower: np.ndarray, upper: np.ndarray, bins: int = ENTROPY_BINS) -> JointEntropy:
    """The entropy of joint angles (n, J) over the joint ranges ``lower``/``upper`` (J,) (a hand's MJCF
    limits, ``Hand.joint_lower`` / ``joint_upper``). Raises ``ValueError`` for no grasps or mismatched shapes."""
    joints = np.asarray(joints, dtype=np.float64)
    lower, upper = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    if joints.ndim != 2 or joints.shape[1] != len(lower) or len(lower) != len(upper):
        raise BadInput(f"joints must be (n, {len(lower)}), got {joints.shape}")
    if not len(joints):
        raise BadInput("the joint-angle entropy needs at least one grasp")
    if bins < 1:
        raise BadInput(f"bins must be at least 1, got {bins}")
    entropies = np.empty(joints.shape[1])
    for j, (column, low, high) in enumerate(zip(joints.T, lower, upper)):
        counts, _ = np.histogram(np.clip(column, low, high), bins=bins, range=(low, high))
        probability = counts[counts > 0] / counts.sum()
        entropies[j] = 0.0 - (probability * np.log(probability)).sum()  # 0.0, not -0.0, for one bin
    return JointEntropy(entropies)
