"""The hand registry: every registered hand against MuJoCo's compiled model, and the ShadowHand unchanged."""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from ugg.hand.geometry import contact_candidates, keypoints, primitives, surface_points
from ugg.hand.kinematics import forward_kinematics
from ugg.hand.registry import DEFAULT_HAND, Hand, HandSpec, get_hand, hand_ids, register_hand
from ugg.hand.rotations import matrix_to_rot6d, quaternion_to_matrix

mujoco = pytest.importorskip("mujoco")

HANDS = ("shadow", "leap")


def mujoco_model(hand: Hand):
    """MuJoCo's compiled model of the hand's MJCF. The LEAP Hand's visual meshes are not vendored, so its
    visual geoms and the meshes only they use are dropped first (they carry no mass: density 0)."""
    path = hand.spec.mjcf_path()
    if not hand.description.visual_meshes and hand.id != "shadow":
        root = ET.parse(path).getroot()
        visual = set(hand.spec.parse.collision_classes)
        used = set()
        for body in root.iter("body"):
            for geom in list(body.findall("geom")):
                if geom.get("class") not in visual:
                    body.remove(geom)
        collision_meshes = {p.file.name for p in hand.description.primitives if p.kind == "mesh"}
        for asset in root.findall("asset"):
            for mesh in list(asset.findall("mesh")):
                if mesh.get("file") not in collision_meshes:
                    asset.remove(mesh)
                else:
                    used.add(mesh.get("name"))
        compiler = root.find("compiler")
        compiler.set("meshdir", str(path.parent / compiler.get("meshdir", "")) + "/")
        return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    return mujoco.MjModel.from_xml_path(str(path))


def random_poses(hand: Hand, rng: np.random.Generator, count: int) -> np.ndarray:
    rotation = Rotation.random(count, random_state=rng).as_matrix()
    return np.concatenate(
        [rng.uniform(-0.3, 0.3, (count, 3)), matrix_to_rot6d(rotation),
         rng.uniform(hand.joint_lower, hand.joint_upper, (count, hand.n_joints))],
        axis=1,
    )


@pytest.mark.parametrize("hand_id", HANDS)
def test_fk_equals_mujocos_compiled_model_to_a_micrometre(hand_id):
    """Link frames for 100 random joint vectors and palm placements: MuJoCo's body frames relative to
    the root body, placed by the same palm pose, agree to 1e-6 m and 1e-6 rad."""
    hand = get_hand(hand_id)
    model = mujoco_model(hand)
    data = mujoco.MjData(model)
    bodies = [model.body(name).id for name in hand.link_names]
    address = [model.joint(name).qposadr[0] for name in hand.joint_names]
    poses = random_poses(hand, np.random.default_rng(1), 100)
    frames = forward_kinematics(hand, torch.from_numpy(poses))
    worst_position = worst_angle = 0.0
    for index, pose in enumerate(poses):
        data.qpos[:] = 0
        data.qpos[address] = pose[9:]
        mujoco.mj_kinematics(model, data)
        root_rotation, root_position = data.xmat[bodies[0]].reshape(3, 3), data.xpos[bodies[0]]
        palm = frames.rotation[index, 0].numpy()
        # Body frames in MuJoCo's root frame, then placed at the pose's palm.
        rotation = palm @ root_rotation.T @ data.xmat[bodies].reshape(-1, 3, 3)
        position = (data.xpos[bodies] - root_position) @ root_rotation @ palm.T + pose[:3]
        worst_position = max(worst_position, np.abs(frames.translation[index].numpy() - position).max())
        worst_angle = max(worst_angle, Rotation.from_matrix(
            np.swapaxes(frames.rotation[index].numpy(), 1, 2) @ rotation).magnitude().max())
    assert worst_position < 1e-6, worst_position
    assert worst_angle < 1e-6, worst_angle


@pytest.mark.parametrize("hand_id", HANDS)
def test_joint_properties_equal_mujocos(hand_id):
    hand = get_hand(hand_id)
    model = mujoco_model(hand)
    joints = [model.joint(name) for name in hand.joint_names]
    dof = [joint.dofadr[0] for joint in joints]
    np.testing.assert_array_equal(np.array([joint.range for joint in joints]), np.stack([hand.joint_lower, hand.joint_upper], 1))
    np.testing.assert_array_equal(hand.joint_armature, model.dof_armature[dof])
    np.testing.assert_array_equal(hand.joint_damping, model.dof_damping[dof])
    np.testing.assert_array_equal(hand.joint_frictionloss, model.dof_frictionloss[dof])
    # The hand's collision geoms are the model's colliding geoms, one for one.
    colliding = sum(1 for g in range(model.ngeom) if model.geom_contype[g] or model.geom_conaffinity[g])
    if hand_id == "leap":
        assert colliding == len(hand.description.primitives) == 71


def test_leap_is_sixteen_joints_of_boxes_and_convex_tips():
    leap = get_hand("leap")
    assert leap.n_joints == 16 and leap.pose_dim == 25
    assert leap.joint_names[:4] == ("if_mcp", "if_rot", "if_pip", "if_dip") and leap.joint_names[-1] == "th_ipl"
    kinds = {p.kind for p in leap.description.primitives}
    assert kinds == {"box", "mesh"}
    meshes = [p for p in leap.description.primitives if p.kind == "mesh"]
    assert [p.name for p in meshes] == ["if_tip", "mf_tip", "rf_tip", "th_tip"]
    assert all(len(p.vertices) <= 52 and len(p.planes) >= 4 for p in meshes)
    assert (0.0 < leap.joint_damping).all() and (leap.joint_armature == 0).all()


def test_leap_tip_hulls_are_mujocos_meshes():
    """Each convex tip, placed in its body by the parser, has MuJoCo's compiled mesh vertices (MuJoCo
    re-centres a mesh on its inertial frame and moves the geom frame to match; the placement agrees)."""
    leap = get_hand("leap")
    model = mujoco_model(leap)
    for primitive in (p for p in leap.description.primitives if p.kind == "mesh"):
        geom = model.geom(primitive.name)
        mesh = geom.dataid[0]
        start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        theirs = model.mesh_vert[start : start + count] @ quaternion_to_matrix(geom.quat).T + geom.pos
        ours = primitive.vertices @ quaternion_to_matrix(primitive.quat).T + primitive.pos
        nearest = np.linalg.norm(ours[:, None] - theirs[None], axis=-1).min(axis=1)
        assert nearest.max() < 1e-6, (primitive.name, nearest.max())


def test_leap_palmar_directions_face_the_grasp_at_the_zero_pose():
    """At joints 0 the fingers lie along the palm's +x and flex towards its -z; the thumb's distal
    links flex towards +x: the palmar direction of every listed link, seen from the palm, says so."""
    leap = get_hand("leap")
    frames = forward_kinematics(leap, torch.tensor(np.r_[0, 0, 0, 1, 0, 0, 0, 1, 0, np.zeros(16)])[None].double())
    for name, direction in leap.spec.palmar_directions.items():
        in_palm = frames.rotation[0, leap.link_names.index(name)].numpy() @ np.array(direction)
        expected = (1.0, 0.0, 0.0) if name.startswith("th_") else (0.0, 0.0, -1.0)
        np.testing.assert_allclose(in_palm, expected, atol=1e-5)
    # And flexing a finger moves its tip that way.
    flexed = np.zeros(16)
    flexed[leap.joint_names.index("if_pip")] = 0.1
    moved = forward_kinematics(leap, torch.tensor(np.r_[0, 0, 0, 1, 0, 0, 0, 1, 0, flexed])[None].double())
    tip = leap.link_names.index("if_ds")
    assert (moved.translation[0, tip] - frames.translation[0, tip])[2] < -1e-3


def test_leap_geometry_has_candidates_keypoints_and_samples_on_its_links():
    leap = get_hand("leap")
    candidates = contact_candidates(leap, per_link=10)
    names = {leap.link_names[link] for link in candidates.link}
    assert names == set(leap.spec.palmar_directions) and len(candidates.points) == 10 * len(names)
    # Every candidate lies on its link's surface, with its normal on the palmar side.
    prims = primitives(leap, torch.device("cpu"), torch.float64)
    from ugg.hand.distance import placed_primitive_distances
    from ugg.hand.geometry import primitive_frames
    from ugg.hand.kinematics import link_frames_in_palm

    links = link_frames_in_palm(leap, torch.zeros(1, 16, dtype=torch.float64))
    placed = torch.einsum("pij,pj->pi", links.rotation[0, candidates.link], torch.tensor(candidates.points)) + links.translation[0, candidates.link]
    distance = placed_primitive_distances(placed[None], primitive_frames(links, prims), prims)[0]
    own = prims.link[None, :] == torch.as_tensor(candidates.link)[:, None]
    assert torch.where(own, distance, -torch.inf).max(dim=-1).values.abs().max() < 1e-9
    palmar = np.array([leap.spec.palmar_directions[leap.link_names[link]] for link in candidates.link])
    assert ((candidates.normals * palmar).sum(-1) > np.cos(np.pi / 4) - 1e-9).all()
    tips = keypoints(leap)
    assert len(tips.points) == 1 + len(leap.description.primitives) + 4
    samples = surface_points(leap, 1024)
    assert len(samples.points) == 1024 and set(np.unique(samples.link)) == {p.link for p in leap.description.primitives}


def test_registry_names_its_hands_and_refuses_unknown_ones_in_one_line():
    assert DEFAULT_HAND == "shadow" and hand_ids()[:1] == ("shadow",) and "leap" in hand_ids()
    assert get_hand("leap") is get_hand("leap") and get_hand(get_hand("leap")) is get_hand("leap")
    with pytest.raises(KeyError, match=r"unknown hand 'allegro'; known: shadow, leap") as error:
        get_hand("allegro")
    assert "\n" not in str(error.value)
    assert get_hand("shadow").digest != get_hand("leap").digest and len(get_hand("leap").digest) == 64

    class Other(HandSpec):
        pass

    with pytest.raises(ValueError, match="already registered"):
        register_hand("leap")(Other)
    with pytest.raises(ValueError, match="hand id"):
        register_hand("Bad Id")(Other)


def test_leap_digest_covers_its_tip_meshes():
    leap = get_hand("leap")
    names = [path.name for path in leap.description.source_files]
    assert names == ["right_hand.xml", "thumb_tip.obj", "tip.obj"]
    digest = hashlib.sha256()
    for path in leap.description.source_files:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    assert digest.hexdigest() == leap.digest


#: Hashes (9 decimals) of ShadowHand outputs on fixed inputs, computed on main before hands were a
#: parameter (commit ae0319b, /tmp script kept in the issue's report): the refactor changed none.
SHADOW_REFERENCE = {
    "fk_R": "ac965e45dd65170b",
    "fk_t": "b833450a4411a5d7",
    "surface": "2698dab5e68fa5eb173cf9b780229227a351bff16f3a7370",
    "cands": "fad0d8c14d5c1698112bdff6a5304b79c0f6d896984ffa27",
    "keypoints": "6255b325674fe88089d7d7efdce1544c983bec14a4672bdd",
    "sd": "3fe5fbd9419d9843",
    "prim_sd": "a46681de5dd6e954",
    "spen": "8ba797ca6de9313e",
    "jlim": "badcdb2baccd5931",
    "anchor": "d95a32c254cb59fa",
    "squeeze": "2a79fa409b5d9e1b",
    "urdf": "ade69a7775af833a",
    "open": "a3ef25997bc0141d",
}


def test_shadowhand_outputs_are_those_of_main_before_the_registry():
    from ugg.hand import distance as D
    from ugg.hand import export as E
    from ugg.hand import squeeze as S
    from ugg.seed.initialization import open_hand_joints

    hand = get_hand("shadow")

    def h(x):
        x = np.asarray(x.detach().numpy() if torch.is_tensor(x) else x, dtype=np.float64)
        return hashlib.sha256(np.round(x, 9).tobytes()).hexdigest()[:16]

    rng = np.random.default_rng(7)
    n = 6
    rotation = Rotation.random(n, random_state=3).as_matrix()
    pose = np.concatenate([rng.uniform(-0.05, 0.05, (n, 3)), matrix_to_rot6d(rotation),
                           rng.uniform(hand.joint_lower, hand.joint_upper, (n, hand.n_joints))], 1)
    pose = torch.tensor(pose, dtype=torch.float64)
    points = torch.tensor(rng.uniform(-0.12, 0.12, (500, 3)))
    normals = torch.nn.functional.normalize(points.clone(), dim=-1)
    frames = forward_kinematics(hand, pose)
    sp, cc, kp = surface_points(hand, 1024), contact_candidates(hand, 10), keypoints(hand)
    out = {
        "fk_R": h(frames.rotation), "fk_t": h(frames.translation),
        "surface": h(sp.points) + h(sp.normals) + h(sp.link),
        "cands": h(cc.points) + h(cc.normals) + h(cc.link),
        "keypoints": h(kp.points) + h(kp.normals) + h(kp.link),
        "sd": h(D.hand_signed_distance(hand, pose, points)),
        "prim_sd": h(D.primitive_signed_distances(hand, pose, points)),
        "spen": h(D.self_penetration(hand, pose)),
        "jlim": h(D.joint_limit_violation(hand, pose[:, 9:] * 1.3)),
        "anchor": h(D.anchor_distance(hand, pose, points[:5])),
        "squeeze": h(S.squeeze(hand, pose, points, normals)),
        "urdf": hashlib.sha256(E.urdf_text(hand).encode()).hexdigest()[:16],
        "open": h(open_hand_joints(hand)),
    }
    assert out == SHADOW_REFERENCE
