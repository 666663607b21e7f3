"""The hand side of a trial, before any engine: penetration, squeeze and the palm pose.

All of it runs on the differentiable hand of :mod:`ugg.hand` in torch (float64
on the CPU: a few thousand points per candidate, where exactness matters more
than speed), batched over candidates in chunks that bound the memory.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ugg.conventions import POSE_JOINTS, POSE_ROT6D, POSE_TRANSLATION
from ugg.objects.instance import ObjectInstance
from workers.trials.protocol import GravityProtocolBase

#: Candidates per torch batch: the signed distances of one batch take
#: CHUNK × N_POINTS × 19 primitives × 3 float64 (about 60 MB at 64).
CHUNK = 64


@dataclass(frozen=True)
class Prepared:
    """The hand side of ``n`` candidates, from :func:`prepare_candidates`.

    ``palm_position`` (n, 3), ``palm_quaternion`` (n, 4), ``squeezed_joints``
    (n, 22), ``max_penetration_m``/``pen_sum_m`` (n,); ``error[i]`` is None or
    why candidate i could not be prepared.
    """

    palm_position: np.ndarray
    palm_quaternion: np.ndarray
    squeezed_joints: np.ndarray
    max_penetration_m: np.ndarray
    pen_sum_m: np.ndarray
    error: tuple[str | None, ...]
    wall_s: float


def squeeze_params(protocol: GravityProtocolBase):
    """The protocol's squeeze as :class:`ugg.hand.squeeze.SqueezeParams` (None for ``"none"``)."""
    from ugg.hand.squeeze import SqueezeParams

    if protocol.squeeze_method == "none":
        return None
    return SqueezeParams(
        depth=protocol.squeeze_depth_m,
        method=protocol.squeeze_method,
        damping=protocol.squeeze_damping,
        gradient_gain=protocol.squeeze_gradient_gain,
        max_joint_step=protocol.squeeze_max_joint_step_rad,
        contact_threshold=protocol.squeeze_contact_threshold_m,
        hand_points=protocol.squeeze_hand_points,
    )


def prepare_candidates(hand, obj: ObjectInstance, poses: np.ndarray, protocol: GravityProtocolBase) -> Prepared:
    """Penetration of the given poses, squeezed joint angles and palm poses of candidates
    (m, hand.pose_dim) of ``hand`` (a ``ugg.hand.registry.Hand``).

    Penetration is measured at the candidate pose itself (the squeeze pushes
    fingers into the object on purpose). A chunk that raises is retried one
    candidate at a time, so a single bad candidate gets ``error`` set and the
    rest are prepared; non-finite results count as errors too.
    """
    tic = time.perf_counter()
    m = len(poses)
    out = {
        "palm_position": np.full((m, 3), np.nan),
        "palm_quaternion": np.full((m, 4), np.nan),
        "squeezed_joints": np.full((m, hand.n_joints), np.nan),
        "max_penetration_m": np.full(m, np.nan),
        "pen_sum_m": np.full(m, np.nan),
    }
    errors: list[str | None] = [None] * m
    for first in range(0, m, CHUNK):
        rows = range(first, min(first + CHUNK, m))
        try:
            _prepare_rows(hand, obj, poses, protocol, list(rows), out)
        except Exception:
            for row in rows:
                try:
                    _prepare_rows(hand, obj, poses, protocol, [row], out)
                except Exception as exc:
                    errors[row] = f"error: preparing the hand: {type(exc).__name__}: {exc}"
    for row in range(m):
        if errors[row] is None and not all(np.isfinite(values[row]).all() for values in out.values()):
            errors[row] = "error: non-finite squeeze or penetration"
    return Prepared(**out, error=tuple(errors), wall_s=time.perf_counter() - tic)


def _prepare_rows(hand, obj: ObjectInstance, poses: np.ndarray, protocol: GravityProtocolBase, rows: list[int], out: dict) -> None:
    import torch

    from ugg.hand.distance import max_penetration, pen_sum
    from ugg.hand.rotations import matrix_to_quaternion, rot6d_to_matrix
    from ugg.hand.squeeze import squeeze

    pose = torch.from_numpy(np.ascontiguousarray(poses[rows], dtype=np.float64))
    points = torch.from_numpy(np.ascontiguousarray(obj.points, dtype=np.float64))
    normals = torch.from_numpy(np.ascontiguousarray(obj.normals, dtype=np.float64))
    with torch.no_grad():
        out["max_penetration_m"][rows] = max_penetration(hand, pose, points).numpy()
        out["pen_sum_m"][rows] = pen_sum(hand, pose, points).numpy()
        params = squeeze_params(protocol)
        if params is None:
            # Unsqueezed, the joints are still driven inside their limits like squeezed ones.
            joints = np.clip(poses[rows][:, POSE_JOINTS], hand.joint_lower, hand.joint_upper)
        else:
            joints = squeeze(hand, pose, points, normals, params).numpy()
    out["squeezed_joints"][rows] = joints
    out["palm_position"][rows] = poses[rows][:, POSE_TRANSLATION]
    out["palm_quaternion"][rows] = matrix_to_quaternion(rot6d_to_matrix(poses[rows][:, POSE_ROT6D]))
