"""Factories of small, valid dataset tables for tests (real Arrow, real Parquet)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from schemas import GRASPS, grasps_schema
from ugg.conventions import N_CONTACTS
from ugg.hand.registry import get_hand


def _fixed(values: np.ndarray, value_type: pa.DataType) -> pa.FixedSizeListArray:
    _rows, width = values.shape
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1), value_type), width)


def grasps_table(n: int = 4, seed: int = 0, hand: str = "shadow") -> pa.Table:
    """``n`` plausible labelled grasps of the registered ``hand`` with every column of the ``grasps`` schema."""
    hand = get_hand(hand)
    schema = grasps_schema(hand.n_joints)
    rng = np.random.default_rng(seed)
    held = rng.random((n, 6)) < 0.5
    anchors = rng.normal(size=(n, 3 * N_CONTACTS)).astype(np.float32)
    columns = {
        "grasp_id": [f"g{seed}-{i}" for i in range(n)],
        "object_id": ["0123456789abcdef"] * n,
        "object_name": ["duck"] * n,
        "scale": pa.array(np.full(n, 0.08, np.float32)),
        "round": pa.array(np.zeros(n, np.int32)),
        "shard": pa.array(np.zeros(n, np.int32)),
        "generator": ["seed-v1"] * n,
        "generator_params": ["{}"] * n,
        "seed": pa.array(np.arange(n, dtype=np.int64)),
        "hand": [hand.id] * n,
        "hand_digest": [hand.identity["digest"]] * n,
        "hand_pose": _fixed(rng.normal(size=(n, hand.pose_dim)).astype(np.float32), pa.float32()),
        "contact_anchors": pa.array([list(a) if i % 2 == 0 else None for i, a in enumerate(anchors)], GRASPS.field("contact_anchors").type),
        "disc_score": pa.array([None] * n, pa.float32()),
        "backend": ["sapien"] * n,
        "protocol": ["gravity-6dir-v1"] * n,
        "protocol_params": ["{}"] * n,
        "squeezed_qpos": _fixed(rng.normal(size=(n, hand.n_joints)).astype(np.float32), pa.float32()),
        "dir_contact": _fixed(held, pa.bool_()),
        "dir_held": _fixed(held, pa.bool_()),
        "dir_displacement_m": _fixed(rng.random((n, 6)).astype(np.float32), pa.float32()),
        "dir_rotation_deg": _fixed(rng.random((n, 6)).astype(np.float32), pa.float32()),
        "max_penetration_m": pa.array(rng.random(n).astype(np.float32) * 0.01),
        "pen_sum_m": pa.array(rng.random(n).astype(np.float32)),
        "success": pa.array(held.any(axis=1)),
        "success_all6": pa.array(held.all(axis=1)),
        "sim_time_s": pa.array(rng.random(n).astype(np.float32)),
        "status": ["ok"] * n,
    }
    return pa.Table.from_pydict(columns, schema=schema)


def json_strings(value):
    """Every string inside a JSON document (e.g. to check a shipped config.json names no machine folder)."""
    if isinstance(value, str):
        yield value
    elif isinstance(value, dict):
        for item in value.values():
            yield from json_strings(item)
    elif isinstance(value, list):
        for item in value:
            yield from json_strings(item)
