from pathlib import Path

import numpy as np
import pytest

from ugg.conventions import POSE_JOINTS, POSE_ROT6D, POSE_TRANSLATION, SCALES
from ugg.generators import make_generator
from ugg.generators.dexgraspnet import DexGraspNetReplay
from ugg.hand.dexgraspnet import load_dexgraspnet_records
from ugg.objects.instance import ObjectInstance
from ugg.reference_data import DEXGRASPNET_SAMPLE, MISSING
from ugg.hand.registry import get_hand

SHADOW = get_hand("shadow")

SAMPLE = DEXGRASPNET_SAMPLE / "dataset"
CODE = "core-mug-8570d9a8d24cb0acbebd3c0c0c70fb03"


def _record(scale: float, tx: float, rz: float = 0.0) -> dict:
    qpos = {name: 0.1 for name in SHADOW.joint_names}
    qpos.update(WRJTx=tx, WRJTy=0.0, WRJTz=0.0, WRJRx=0.0, WRJRy=0.0, WRJRz=rz)
    return {"scale": np.float64(scale), "qpos": qpos}


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    # Scales as DexGraspNet stores them: float32 values widened to float64.
    records = [_record(float(np.float32(0.06)), 0.1), _record(0.1, 0.2, np.pi / 2), _record(float(np.float32(0.06)), 0.3)]
    np.save(tmp_path / "sem-Bottle-1234.npy", np.array(records, dtype=object), allow_pickle=True)
    np.save(tmp_path / "core-mug-5678.npy", np.array([_record(0.08, 0.0)], dtype=object), allow_pickle=True)
    return tmp_path


def _object(name: str, scale: float) -> ObjectInstance:
    points = np.zeros((4, 3), np.float32)
    return ObjectInstance(name, name, scale, points, np.zeros((1, 3), np.int64), ((points, np.zeros((1, 3))),), points, points)


def test_replay_spec_lists_the_records(folder):
    replay = make_generator(f"dexgraspnet:{folder}")
    assert isinstance(replay, DexGraspNetReplay) and replay.id == "dexgraspnet-replay-v1"
    assert replay.codes == ("core-mug-5678", "sem-Bottle-1234")
    assert replay.params_dict() == {"directory": str(folder)}


def test_object_names_match_a_code_exactly_or_by_containing_it(folder):
    replay = DexGraspNetReplay(folder)
    assert replay.code_for("sem-Bottle-1234") == "sem-Bottle-1234"
    assert replay.code_for("dexgraspnet:core-mug-5678") == "core-mug-5678"
    assert replay.code_for("duck") is None
    with pytest.raises(KeyError, match="duck"):
        replay.scales_for("duck")


def test_recorded_scales_and_grasps_come_back_as_recorded(folder):
    replay = DexGraspNetReplay(folder)
    scales = replay.scales_for("sem-Bottle-1234")
    assert scales == (float(np.float32(0.06)), 0.1)
    small = replay.grasps_for("sem-Bottle-1234", scales[0])
    assert small.contact_anchors is None and small.hand_poses.dtype == np.float32
    assert np.allclose(small.hand_poses[:, POSE_TRANSLATION], [[0.1, 0, 0], [0.3, 0, 0]])
    assert np.allclose(small.hand_poses[:, POSE_JOINTS], 0.1)
    turned = replay.grasps_for("sem-Bottle-1234", 0.1).hand_poses[0, POSE_ROT6D]
    assert np.allclose(turned, [0, 1, 0, -1, 0, 0], atol=1e-6)  # 90° about z: x -> y, y -> -x
    # The project's nominal 0.06 finds the float32-rounded record.
    assert len(replay.grasps_for("sem-Bottle-1234", SCALES[0])) == 2
    with pytest.raises(KeyError, match="recorded"):
        replay.grasps_for("sem-Bottle-1234", 0.15)


def test_sample_ignores_count_and_seed(folder):
    replay = DexGraspNetReplay(folder)
    candidates = replay.sample(_object("sem-Bottle-1234", 0.1), n=32, seed=7)
    assert len(candidates) == 1
    assert np.array_equal(candidates.hand_poses, replay.grasps_for("sem-Bottle-1234", 0.1).hand_poses)


def test_the_dexgraspnet_sample_replays_every_grasp_once():
    if not SAMPLE.is_dir():
        pytest.skip(MISSING)
    replay = DexGraspNetReplay(SAMPLE)
    scales = replay.scales_for(CODE)
    assert len(scales) == 5 and np.allclose(scales, SCALES, rtol=1e-6)
    poses = [replay.grasps_for(CODE, scale).hand_poses for scale in scales]
    assert sum(len(p) for p in poses) == len(load_dexgraspnet_records(SAMPLE / f"{CODE}.npy"))
    assert all(p.shape[1] == SHADOW.pose_dim and np.isfinite(p).all() for p in poses)


def test_a_record_file_that_names_any_other_global_is_refused_without_running_it(tmp_path):
    class Payload:
        def __reduce__(self):
            return (print, ("this must never run",))

    evil = tmp_path / "evil.npy"
    np.save(evil, np.array([{"qpos": {}, "scale": 0.1, "x": Payload()}], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match=r"evil.npy: unreadable records .*refuses to load builtins.print"):
        load_dexgraspnet_records(evil)
    (tmp_path / "plain.npy").write_bytes(b"not numpy")
    with pytest.raises(ValueError, match=r"plain\.npy: not a \.npy file"):
        load_dexgraspnet_records(tmp_path / "plain.npy")
