"""DexGraspNet's validated grasps, imported through the palm root and static-xyz Euler, rest on
their objects: the import is right only if every frame convention is."""

from __future__ import annotations

import numpy as np
import torch
import transforms3d

from ugg.hand.dexgraspnet import load_dexgraspnet_records, read_dexgraspnet_grasps
from ugg.hand.distance import hand_signed_distance
from ugg.hand.rotations import matrix_to_rot6d
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")


def closest_approach(poses: np.ndarray, scales: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Per grasp, the largest hand signed distance over the object's points (the object is the
    unit mesh times the grasp's scale): > 0 is the max penetration, < 0 the gap."""
    result = np.empty(len(poses))
    for scale in np.unique(scales):
        chosen = scales == scale
        distances = hand_signed_distance(SHADOW, torch.from_numpy(poses[chosen]).float(), torch.from_numpy(points * scale).float())
        result[chosen] = distances.amax(dim=-1).numpy()
    return result


def test_reader_keeps_file_order_and_conventions(dexgraspnet_sample):
    grasp_file = sorted((dexgraspnet_sample / "dataset").glob("*.npy"))[0]
    records = load_dexgraspnet_records(grasp_file)
    poses, scales = read_dexgraspnet_grasps(grasp_file)
    assert poses.dtype == np.float32 and poses.shape == (len(records), 31) and scales.shape == (len(records),)
    for index in (0, len(records) // 2, len(records) - 1):
        qpos = records[index]["qpos"]
        assert scales[index] == records[index]["scale"]
        np.testing.assert_allclose(poses[index, :3], [qpos["WRJTx"], qpos["WRJTy"], qpos["WRJTz"]], rtol=1e-6)
        rotation = transforms3d.euler.euler2mat(qpos["WRJRx"], qpos["WRJRy"], qpos["WRJRz"], "sxyz")
        np.testing.assert_allclose(poses[index, 3:9], matrix_to_rot6d(rotation), atol=1e-6)
        np.testing.assert_allclose(poses[index, 9:], [qpos[name] for name in SHADOW.joint_names], rtol=1e-6)


def test_imported_grasps_touch_without_penetrating(dexgraspnet_objects):
    for sample in dexgraspnet_objects:
        approach = closest_approach(sample.poses, sample.scales, sample.points)
        penetration = np.clip(approach, 0, None)
        assert np.median(penetration) < 0.0015, sample.code
        assert np.percentile(penetration, 90) < 0.003, sample.code
        assert np.mean(approach > -0.002) >= 0.95, f"{sample.code}: hand within 2 mm of the object"


def test_intrinsic_euler_would_be_caught(dexgraspnet_sample, dexgraspnet_objects):
    # Negative control: reading WRJR* as intrinsic xyz (R = Rx Ry Rz) must fail the check above.
    sample = dexgraspnet_objects[0]
    records = load_dexgraspnet_records(dexgraspnet_sample / "dataset" / f"{sample.code}.npy")
    poses = sample.poses.astype(np.float64)
    for index, record in enumerate(records):
        angles = [record["qpos"][key] for key in ("WRJRx", "WRJRy", "WRJRz")]
        poses[index, 3:9] = matrix_to_rot6d(transforms3d.euler.euler2mat(*angles, "rxyz"))
    penetration = np.clip(closest_approach(poses, sample.scales, sample.points), 0, None)
    assert np.percentile(penetration, 90) > 0.003
