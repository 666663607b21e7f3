import dataclasses
import json
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pytest

from schemas import GRASPS
from workers.trials import (
    LABEL_COLUMNS,
    PROTOCOL_ID,
    PROTOCOLS,
    GravityProtocol,
    GravityProtocolV1,
    GravityProtocolV2,
    TrialLabels,
    aliases,
    backend_ids,
    backend_protocol,
    default_backend,
    default_protocol_json,
    make_backend,
    protocol_by_id,
    protocol_from_json,
    resolve_backend,
)


def test_protocol_defaults_are_design_section_4():
    protocol = GravityProtocolV1()
    assert protocol.id == "gravity-6dir-v1"
    assert (protocol.friction, protocol.object_density_kg_m3, protocol.gravity_m_s2) == (3.0, 500.0, 9.8)
    assert protocol.physics_steps == 200 and protocol.physics_dt_s == pytest.approx(1 / 120)
    assert (protocol.solver_position_iterations, protocol.solver_velocity_iterations) == (8, 0)
    assert (protocol.held_displacement_m, protocol.penetration_threshold_m) == (0.02, 0.005)
    assert (protocol.drive_stiffness, protocol.drive_damping) == (1000.0, 0.0)
    assert (protocol.squeeze_method, protocol.squeeze_depth_m) == ("dls", 0.005)
    assert not protocol.joint_dynamics().armature and not protocol.joint_dynamics().damping


def test_the_default_protocol_is_v2_v1_plus_armature_iterations_and_a_gentler_squeeze():
    v1, v2 = GravityProtocolV1(), GravityProtocol()
    assert type(v2) is GravityProtocolV2 and v2.id == PROTOCOL_ID == "gravity-6dir-v2"
    assert set(PROTOCOLS) == {"gravity-6dir-v1", "gravity-6dir-v2"}
    assert v2.joint_dynamics().armature and v2.solver_position_iterations > v1.solver_position_iterations
    # Everything else is v1's.
    assert v2.squeeze_max_joint_step_rad < v1.squeeze_max_joint_step_rad
    shared = {f.name for f in dataclasses.fields(GravityProtocolV1)} - {"solver_position_iterations",
                                                                        "squeeze_max_joint_step_rad"}
    assert {name: getattr(v2, name) for name in shared} == {name: getattr(v1, name) for name in shared}
    # The diagnosis stays with the class, so nobody drops the armature unknowingly.
    assert "armature" in GravityProtocolV2.__doc__ and "push-out" in GravityProtocolV2.__doc__
    assert protocol_by_id("gravity-6dir-v1") == v1 and protocol_by_id() == v2
    assert protocol_by_id("gravity-6dir-v2", steps=50).steps == 50
    with pytest.raises(KeyError, match="known: gravity-6dir-v1, gravity-6dir-v2"):
        protocol_by_id("gravity-6dir-v9")


def test_v1_json_has_exactly_the_fields_of_before_v2():
    # Rows labelled before v2 existed must still parse, and v1 must still write the same text.
    data = json.loads(GravityProtocolV1().to_json())
    assert "mjcf_joint_armature" not in data and data["id"] == "gravity-6dir-v1"
    assert protocol_from_json(GravityProtocolV1().to_json()) == GravityProtocolV1()
    assert type(protocol_from_json(GravityProtocol().to_json())) is GravityProtocolV2
    with pytest.raises(ValueError, match="gravity-6dir-v2"):
        GravityProtocolV2.from_json(GravityProtocolV1().to_json())
    with pytest.raises(ValueError, match="known ids"):
        protocol_from_json(json.dumps({**data, "id": "gravity-6dir-v0"}))


def test_protocol_json_round_trips_and_is_canonical():
    protocol = GravityProtocol(squeeze_depth_m=0.001, early_stop=False, steps=50)
    text = protocol.to_json()
    assert GravityProtocol.from_json(text) == protocol
    assert protocol_from_json(text) == protocol
    assert text == GravityProtocol(steps=50, early_stop=False, squeeze_depth_m=0.001).to_json()
    data = json.loads(text)
    assert data["id"] == PROTOCOL_ID
    assert set(data) == {"id"} | {f.name for f in dataclasses.fields(GravityProtocol)}


def test_protocol_json_refuses_other_ids_and_unknown_or_missing_fields():
    data = json.loads(GravityProtocol().to_json())
    with pytest.raises(ValueError, match="gravity-6dir-v2"):
        GravityProtocol.from_json(json.dumps({**data, "id": "gravity-6dir-v0"}))
    with pytest.raises(ValueError, match="unknown \\['typo_m'\\]"):
        GravityProtocol.from_json(json.dumps({**data, "typo_m": 1.0}))
    del data["friction"]
    with pytest.raises(ValueError, match="missing \\['friction'\\]"):
        GravityProtocol.from_json(json.dumps(data))


@pytest.mark.parametrize(
    "change",
    [{"friction": 0.0}, {"dt_s": float("nan")}, {"steps": 0}, {"substeps": 1.5}, {"squeeze_method": "hard"},
     {"contact_offset_m": 0.001, "rest_offset_m": 0.002}, {"squeeze_depth_m": -0.001},
     {"mjcf_joint_armature": 1}],
)
def test_protocol_refuses_meaningless_values(change):
    with pytest.raises(ValueError):
        GravityProtocol(**change)


def test_protocol_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        GravityProtocol().friction = 1.0


def test_registry_has_versioned_ids_and_resolves_short_names():
    assert set(backend_ids()) == {
        *(f"{engine}-gravity-v{version}" for engine in ("sapien", "pybullet") for version in (1, 2)),
        "pybullet-gravity-v2.1",  # -v2 with a sleep rule: the same protocol, a new engine revision
    }
    assert aliases() == {"sapien": "sapien-gravity-v2", "pybullet": "pybullet-gravity-v2.1"}
    assert backend_protocol("pybullet-gravity-v2.1") == backend_protocol("pybullet-gravity-v2") == "gravity-6dir-v2"
    assert default_backend() == "sapien-gravity-v2"
    assert resolve_backend("pybullet-gravity-v1") == "pybullet-gravity-v1"
    with pytest.raises(KeyError, match="known: sapien, pybullet, sapien-gravity-v2"):
        resolve_backend("mujoco")
    for name in backend_ids():
        protocol = protocol_by_id(backend_protocol(name), steps=10)
        backend = make_backend(name, protocol)
        assert backend.name == name and backend.protocol is protocol
        assert make_backend(name).protocol == protocol_by_id(backend_protocol(name))
        assert "Success conditions" in type(backend).__doc__
        assert json.loads(default_protocol_json(name)) == json.loads(protocol_by_id(backend_protocol(name)).to_json())


def test_a_backend_registers_itself_once(scratch_backend_registry):
    from workers.trials.backend import TrialBackend, register_backend

    with pytest.raises(ValueError, match="registered twice"):
        register_backend("sapien-gravity-v2", engine="sapien")(type("Again", (TrialBackend,), {}))
    with pytest.raises(ValueError, match="already has a current backend"):
        register_backend("sapien-gravity-v9", engine="sapien", current=True)(type("Rival", (TrialBackend,), {}))


def test_short_names_follow_the_protocol_and_ids_refuse_another_version():
    v1 = GravityProtocolV1(steps=10)
    assert resolve_backend("sapien", "gravity-6dir-v1") == "sapien-gravity-v1"
    assert resolve_backend("pybullet", "gravity-6dir-v2") == "pybullet-gravity-v2.1"
    assert resolve_backend("pybullet-gravity-v2", "gravity-6dir-v2") == "pybullet-gravity-v2"  # still selectable
    # Replaying a v1 row with a short engine name runs that engine's v1 backend.
    assert make_backend("pybullet", v1).name == "pybullet-gravity-v1"
    with pytest.raises(ValueError, match="runs 'gravity-6dir-v2', not 'gravity-6dir-v1'"):
        make_backend("sapien-gravity-v2", v1)
    with pytest.raises(ValueError, match="runs 'gravity-6dir-v1'"):
        resolve_backend("sapien-gravity-v1", "gravity-6dir-v2")
    with pytest.raises(KeyError, match="unknown trial protocol"):
        resolve_backend("sapien", "gravity-6dir-v7")
    from workers.trials.sapien_backend import SapienGravityBackend

    with pytest.raises(ValueError, match="runs gravity-6dir-v2"):
        SapienGravityBackend(v1)


def test_importing_the_package_loads_no_engine_torch_or_mcap():
    code = (
        "import sys, workers.trials; "
        "heavy = [m for m in ('sapien', 'pybullet', 'torch', 'mcap') if m in sys.modules]; "
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def _labels(n: int) -> TrialLabels:
    rng = np.random.default_rng(0)
    held = rng.random((n, 6)) < 0.5
    return TrialLabels(
        backend="sapien-gravity-v2",
        protocol=PROTOCOL_ID,
        protocol_params=GravityProtocol().to_json(),
        squeezed_qpos=rng.normal(size=(n, 22)).astype(np.float32),
        dir_contact=held,
        dir_held=held,
        dir_displacement_m=rng.random((n, 6)).astype(np.float32),
        dir_rotation_deg=rng.random((n, 6)).astype(np.float32),
        max_penetration_m=np.zeros(n, np.float32),
        pen_sum_m=np.zeros(n, np.float32),
        success=held.any(axis=1),
        success_all6=held.all(axis=1),
        sim_time_s=np.ones(n, np.float32),
        status=("ok",) * (n - 1) + ("error: boom",),
    )


def test_label_columns_have_the_grasps_schema_types():
    labels = _labels(5)
    columns = labels.arrow_columns()
    assert tuple(columns) == LABEL_COLUMNS
    for name, column in columns.items():
        assert column.type == GRASPS.field(name).type, name
        assert len(column) == 5
    table = pa.table(columns)
    assert table.column("status").to_pylist()[-1] == "error: boom"
    assert labels.ok.tolist() == [True] * 4 + [False]


def test_labels_refuse_a_wrong_shape_or_dtype():
    good = _labels(3)
    with pytest.raises(ValueError, match="dir_held"):
        dataclasses.replace(good, dir_held=good.dir_held[:, :5])
    with pytest.raises(ValueError, match="squeezed_qpos"):
        dataclasses.replace(good, squeezed_qpos=good.squeezed_qpos.astype(np.float64))


def test_pybullet_refuses_the_mjcf_damping_it_cannot_apply_stably():
    with pytest.raises(ValueError, match="explicitly"):
        make_backend("pybullet-gravity-v2", GravityProtocolV2(mjcf_joint_damping=True))
    assert make_backend("sapien-gravity-v2", GravityProtocolV2(mjcf_joint_damping=True)).protocol.joint_dynamics().damping
