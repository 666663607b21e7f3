"""PyBullet backends of the gravity trial: ``pybullet-gravity-v2.1`` and ``-v2`` (protocol ``gravity-6dir-v2``), ``-v1``.

The same protocol as SAPIEN, mapped onto Bullet's multibody solver; the
engine-specific choices, fixed by the backend id, are in :data:`ENGINE_SETTINGS`
(v1), :data:`ENGINE_SETTINGS_V2` and :data:`ENGINE_SETTINGS_V2_1` and explained
where they are applied. ``-v2.1`` is ``-v2`` plus a sleep rule (:data:`REST_RULE`):
Bullet's multibodies do not sleep within a trial, so without it every held
direction runs all its steps.

What Bullet cannot express of v2: the MJCF's joint armature (a multibody joint
has no rotor inertia; the finger links keep their bare MJCF inertias) and its
friction loss (Bullet's joint friction is a motor, and each joint's one motor
is the position drive). The MJCF's damping it could take (``jointDamping``),
but Bullet applies it explicitly, stable only for steps below 2 I / b (2e-4 s
for 0.1 N m s/rad on a 1e-5 kg m² finger link): at 1/120 s, 40 times that,
a freely turning joint spun up to Bullet's velocity cap within 20 steps
(measured), so a protocol with ``mjcf_joint_damping`` is refused here.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ugg.conventions import DIRECTIONS
from ugg.errors import BadInput
from ugg.objects.instance import ObjectInstance
from workers.trials.backend import SlotEngine, SlotStart, SlotState, TrialBackend, register_backend
from workers.trials.protocol import GravityProtocolBase, GravityProtocolV1, GravityProtocolV2

#: Engine settings of ``pybullet-gravity-v1`` (beyond the protocol's).
ENGINE_SETTINGS: dict = {
    "engine": "pybullet direct",
    # Bullet multiplies the two bodies' friction coefficients: each gets sqrt(friction).
    "friction_combination": "product",
    # PhysX's drive is an implicit spring, stable at any stiffness; with 1000 N m/rad on finger
    # links of 1e-5 kg m² it acts as a stiff position constraint. Bullet's POSITION_CONTROL motor
    # is one: a velocity constraint closing position_gain of the error per step, up to a force
    # limit of stiffness x 0.1 rad (10x that changed no label: the limit never binds). An
    # explicit PD torque at this stiffness is unstable at 1/120 s.
    "position_gain": 1.0,
    "velocity_gain": 1.0,
    "max_force_per_stiffness_rad": 0.1,
    # Contact error reduction (Bullet's default): how much penetration a step corrects; 0.05 to
    # 0.8 moved the labels less than the sampling noise of the sweep.
    "contact_erp": 0.2,
    "friction_erp": 0.2,
    # PhysX clamps friction per axis of its patch (a pyramid), Bullet by default on a cone, which
    # is weaker off the axes: the pyramid held 95 % of the directions SAPIEN held, the cone 90 %.
    "cone_friction": False,
    # Bullet's sequential-impulse solver has one iteration count, and grasps need more than TGS's
    # 8 position iterations: with the pyramid, 8 held 91 % of SAPIEN-held directions, 16-20 held
    # 95-96 % (no gain above), each iteration costing about 3 % of a step.
    "solver_iterations": 20,
    # Friction anchors keep a contact's static-friction point while it persists (PhysX's patch
    # friction does the same); without them a squeezed object creeps out: 77 % vs 69 % of the
    # direction labels equal to SAPIEN's.
    "friction_anchor": True,
    # Bullet's default. Persistent points, and so friction anchors, live within this distance:
    # 5 mm or 2 mm made the steps 15 % cheaper but held 10 % fewer SAPIEN-held directions.
    "contact_breaking_threshold_m": 0.02,
    # Every iteration runs (no early exit on a small residual) and contact pairs are sorted, so a
    # trial's arithmetic is the same whatever the client did before.
    "solver_residual_threshold": 0.0,
    "deterministic_overlapping_pairs": True,
}

#: Engine settings of ``pybullet-gravity-v2``: v1's. Of v2's changes Bullet takes only the squeeze's
#: clip (it has no joint armature, and its iteration count is its own).
ENGINE_SETTINGS_V2: dict = dict(ENGINE_SETTINGS)

#: When a ``pybullet-gravity-v2.1`` slot counts as asleep, PhysX's rule in Bullet's terms: once the
#: object has stayed within ``drift_m`` and ``drift_deg`` of where it is now, touching the hand, at
#: every look of the last ``quiet_s`` (PhysX's default wake-counter time), the slot is reported at
#: rest and the trial ends there with its current state (as a sleeping PhysX island would stay).
#: Bullet's own multibody sleep needs 2 s of low velocities, longer than a trial, and velocities
#: are the wrong test here: under the stiff motors grasps that hold jitter (at the end of a tenth
#: of the held directions a finger joint turns faster than 1.4 rad/s and the object moves faster
#: than 7 mm/s), so the rule looks at where the object goes, not how fast it shakes. Measured
#: (benchmarks/README.md, PyBullet): on every 5th sample grasp, 0.5 mm over 0.4 s changed no
#: ``dir_held`` against running every direction to its end and left 54 % of the looks, where a
#: velocity rule (5 mm/s, 0.3 rad/s, joints 1 rad/s) left 67 %; on every 4th, 1 of 750 directions
#: changed (held at rest, lost later in the full run).
REST_RULE: dict = {
    "drift_m": 0.0005,
    "drift_deg": 1.0,
    "quiet_s": 0.4,
}

#: Engine settings of ``pybullet-gravity-v2.1``: v2's and the sleep rule.
ENGINE_SETTINGS_V2_1: dict = {**ENGINE_SETTINGS_V2, "rest_rule": REST_RULE}


#: PyBullet keeps a collision shape once a body has used it (removeCollisionShape refuses), so
#: a client is replaced after this many objects to bound the memory of a long-lived worker.
OBJECTS_PER_CLIENT = 64


@register_backend("pybullet-gravity-v2", engine="pybullet")
class PybulletGravityBackend(TrialBackend):
    """Six-direction gravity trials in PyBullet (DIRECT, Bullet multibody), DESIGN §4: ``pybullet-gravity-v2``.

    Each trial: the exported hand URDF (fixed palm at the grasp pose, joints
    POSITION_CONTROL-driven from and towards the squeezed angles) and the
    object as one body of its convex parts (mass and inertia from
    ``object_density_kg_m3``), world gravity off and a force m·g along the
    direction applied at the object's centre of mass every physics step, so the
    hand feels no gravity. Protocol parameters map as: ``contact_offset_m`` →
    each body's contact processing threshold, ``friction`` → sqrt(friction) on
    each body (Bullet multiplies them), ``drive_stiffness`` → the motors' force
    limit (see :data:`ENGINE_SETTINGS`); the solver's iteration count is this
    backend's own (``solver_iterations``), not the protocol's TGS counts; the
    protocol's MJCF joint armature has no Bullet counterpart and is left out,
    and its MJCF joint damping is refused (unstable, see the module docstring).

    Success conditions: those of :class:`~workers.trials.protocol.GravityProtocolBase`
    (the protocol is the task; both backends label by the same rules).
    """

    engine_settings = ENGINE_SETTINGS_V2
    protocol_class = GravityProtocolV2

    def __init__(self, protocol: GravityProtocolBase | None = None, **options):
        super().__init__(protocol, **options)
        if self.protocol.joint_dynamics().damping:
            raise BadInput(f"{self.name}: Bullet applies joint damping explicitly, unstable on the bare finger "
                             "links at the protocol's step; use mjcf_joint_damping=False")

    def _make_engine(self) -> SlotEngine:
        return PybulletEngine(self.protocol, self.slots, self.engine_settings, hand=self.hand)


@register_backend("pybullet-gravity-v2.1", engine="pybullet", current=True)
class PybulletGravityBackendV2_1(PybulletGravityBackend):
    """``pybullet-gravity-v2.1``, the current PyBullet backend: ``-v2`` plus the sleep rule :data:`REST_RULE`.

    Same engine, same protocol (``gravity-6dir-v2``); a direction whose slot
    stays quiet for 0.4 s ends early with its state then, as a sleeping PhysX
    island does in ``sapien-gravity-v2``. Its labels differ from ``-v2``'s only
    where a grasp quiet for 0.4 s would have moved later (measured:
    benchmarks/README.md), and its recorded displacements and rotations of
    such directions are those at the stop.

    Success conditions: those of :class:`~workers.trials.protocol.GravityProtocolBase`.
    """

    engine_settings = ENGINE_SETTINGS_V2_1


@register_backend("pybullet-gravity-v1", engine="pybullet", current=True)
class PybulletGravityBackendV1(PybulletGravityBackend):
    """``pybullet-gravity-v1``: Bullet running ``gravity-6dir-v1`` with :data:`ENGINE_SETTINGS`.

    Success conditions: those of :class:`~workers.trials.protocol.GravityProtocolBase`.
    """

    engine_settings = ENGINE_SETTINGS
    protocol_class = GravityProtocolV1


def _import_pybullet():
    """``import pybullet`` without the "pybullet build time: ..." line its C module prints on import
    (noise in a user's terminal and in scripts' output): both file descriptors go to /dev/null
    for the first import only."""
    import sys

    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        import pybullet
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)
    return pybullet


class PybulletEngine(SlotEngine):
    """One PyBullet DIRECT client per slot, each holding one hand and the current object."""

    def __init__(self, protocol: GravityProtocolBase, n_slots: int, settings: dict = ENGINE_SETTINGS, *, hand):
        from ugg.hand.registry import get_hand

        self._p = _import_pybullet()
        self.hand = get_hand(hand)
        self.protocol = protocol
        self.settings = settings
        self.n_slots = n_slots
        self._tempdir = tempfile.TemporaryDirectory(prefix="ugg-pybullet-")
        self._folder = Path(self._tempdir.name)
        self._object_count = 0
        self._mass = 0.0
        self._connect()

    def _connect(self) -> None:
        """Fresh clients, each with the hand and no object."""
        n = self.n_slots
        self._clients = [self._new_client() for _ in range(n)]
        self._hands = [self._load_hand(client) for client in self._clients]
        self._objects: list[int | None] = [None] * n
        self._object_shape: list[int | None] = [None] * n
        self._force = [np.zeros(3)] * n
        self._active = [False] * n
        # Per slot: physics steps since the trial's start, and its looks so far (step, object position,
        # quaternion, contact) for the sleep rule.
        self._steps_done = [0] * n
        self._looks: list[list[tuple[int, np.ndarray, np.ndarray, bool]]] = [[] for _ in range(n)]
        self._objects_in_clients = 0

    def _disconnect(self) -> None:
        for client in self._clients:
            try:
                self._p.disconnect(physicsClientId=client)
            except Exception:  # already gone with a crashed server
                pass
        self._clients = []

    def _new_client(self) -> int:
        p = self._p
        client = p.connect(p.DIRECT)
        p.setGravity(0.0, 0.0, 0.0, physicsClientId=client)
        p.setPhysicsEngineParameter(
            fixedTimeStep=self.protocol.physics_dt_s,
            numSubSteps=0,
            numSolverIterations=self.settings["solver_iterations"],
            contactBreakingThreshold=self.settings["contact_breaking_threshold_m"],
            erp=self.settings["contact_erp"],
            contactERP=self.settings["contact_erp"],
            frictionERP=self.settings["friction_erp"],
            solverResidualThreshold=self.settings["solver_residual_threshold"],
            deterministicOverlappingPairs=int(self.settings["deterministic_overlapping_pairs"]),
            enableConeFriction=int(self.settings["cone_friction"]),
            physicsClientId=client,
        )
        return client

    def _load_hand(self, client: int):
        from ugg.hand.export import load_in_pybullet

        p = self._p
        body, joint_indices = load_in_pybullet(self.hand, client)
        each = math.sqrt(self.protocol.friction)
        for link in range(-1, p.getNumJoints(body, physicsClientId=client)):
            p.changeDynamics(
                body, link, lateralFriction=each, spinningFriction=0.0, rollingFriction=0.0, restitution=0.0,
                linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                frictionAnchor=int(self.settings["friction_anchor"]),
                contactProcessingThreshold=self.protocol.contact_offset_m, physicsClientId=client,
            )
        # loadURDF without URDF_USE_SELF_COLLISION: no self-collision, as the overlapping capsules need.
        return body, list(map(int, joint_indices))

    def load_object(self, obj: ObjectInstance) -> None:
        p = self._p
        import trimesh

        # Mass properties of the parts' hulls; a flat part (a thin wall) collides but weighs nothing.
        with np.errstate(invalid="ignore", divide="ignore"):  # trimesh divides by a flat hull's 0 volume
            hulls = [trimesh.Trimesh(v, f, process=False).convex_hull for v, f in obj.parts]
            hulls = [h for h in hulls if h.volume > 0]
        volume = sum(h.volume for h in hulls)
        if not volume > 0:
            raise BadInput(f"{obj.object_id}: the convex parts enclose no volume")
        self._mass = self.protocol.object_density_kg_m3 * volume
        com = sum(h.volume * h.center_mass for h in hulls) / volume
        # trimesh's moments are for unit density (mass = volume): about the object origin here.
        inertia = sum(h.moment_inertia_frame(np.eye(4)) for h in hulls) * self.protocol.object_density_kg_m3
        # Parallel axis theorem: from the object origin to the centre of mass.
        inertia = inertia - self._mass * (np.dot(com, com) * np.eye(3) - np.outer(com, com))
        principal, axes = np.linalg.eigh(inertia)
        if np.linalg.det(axes) < 0:
            axes[:, 2] = -axes[:, 2]
        self._com = com
        self._principal = principal
        self._inertia_quat_xyzw = _matrix_to_xyzw(axes)
        self._object_inertial = (com.tolist(), self._inertia_quat_xyzw)
        # PyBullet takes a compound of convex hulls from an OBJ with one `o` group per part. It
        # caches files by name: a name is never reused, and the file goes once the shape exists.
        parts_file = self._folder / f"{obj.object_id}-{self._object_count}.obj"
        self._object_count += 1
        parts_file.write_text(_parts_obj(obj.parts))
        if self._objects_in_clients >= OBJECTS_PER_CLIENT:
            self._disconnect()
            self._connect()
        self._objects_in_clients += 1
        try:
            for slot, client in enumerate(self._clients):
                # The previous object's body goes (left behind, it would collide and cost every step).
                if self._objects[slot] is not None:
                    p.removeBody(self._objects[slot], physicsClientId=client)
                    self._objects[slot] = None
                shape = p.createCollisionShape(p.GEOM_MESH, fileName=str(parts_file), physicsClientId=client)
                if shape < 0:
                    raise RuntimeError(f"{obj.object_id}: PyBullet refused the convex parts")
                self._object_shape[slot] = shape
        finally:
            parts_file.unlink()

    def _new_object(self, slot: int) -> int:
        p = self._p
        client = self._clients[slot]
        body = p.createMultiBody(
            baseMass=self._mass,
            baseCollisionShapeIndex=self._object_shape[slot],
            basePosition=[0.0, 0.0, 0.0],
            baseOrientation=[0.0, 0.0, 0.0, 1.0],
            baseInertialFramePosition=self._com.tolist(),
            baseInertialFrameOrientation=self._inertia_quat_xyzw,
            physicsClientId=client,
        )
        p.changeDynamics(
            body, -1, localInertiaDiagonal=self._principal.tolist(), lateralFriction=math.sqrt(self.protocol.friction),
            spinningFriction=0.0, rollingFriction=0.0, restitution=0.0, linearDamping=0.0, angularDamping=0.0,
            frictionAnchor=int(self.settings["friction_anchor"]),
            contactProcessingThreshold=self.protocol.contact_offset_m, physicsClientId=client,
        )
        return body

    # ------------------------------------------------------------------ the slot contract

    def start(self, slot: int, start: SlotStart) -> None:
        from ugg.hand.export import set_pybullet_root_pose

        p = self._p
        client = self._clients[slot]
        if self._objects[slot] is not None:
            # A new body drops every contact cache of the old one with the hand.
            p.removeBody(self._objects[slot], physicsClientId=client)
        self._objects[slot] = self._new_object(slot)
        hand, joints = self._hands[slot]
        set_pybullet_root_pose(client, hand, start.palm_position, start.palm_quaternion)
        for index, angle in zip(joints, start.joints):
            p.resetJointState(hand, index, float(angle), 0.0, physicsClientId=client)
        stiffness = self.protocol.drive_stiffness
        p.setJointMotorControlArray(
            hand, joints, p.POSITION_CONTROL,
            targetPositions=[float(a) for a in start.joints],
            targetVelocities=[0.0] * len(joints),
            forces=[stiffness * self.settings["max_force_per_stiffness_rad"]] * len(joints),
            positionGains=[self.settings["position_gain"]] * len(joints),
            velocityGains=[self.settings["velocity_gain"]] * len(joints),
            physicsClientId=client,
        )
        self._force[slot] = self._mass * self.protocol.gravity_m_s2 * np.array(DIRECTIONS[start.direction])
        self._active[slot] = True
        self._steps_done[slot] = 0
        self._looks[slot] = []

    def step(self, count: int) -> None:
        p = self._p
        for slot, client in enumerate(self._clients):
            if not self._active[slot]:
                continue
            body, force = self._objects[slot], self._force[slot].tolist()
            for _ in range(count):
                # External forces are cleared after every step: gravity on the object only.
                centre = p.getBasePositionAndOrientation(body, physicsClientId=client)[0]
                p.applyExternalForce(body, -1, force, centre, p.WORLD_FRAME, physicsClientId=client)
                p.stepSimulation(physicsClientId=client)
            self._steps_done[slot] += count

    def read(self, slots: Sequence[int]) -> SlotState:
        p = self._p
        k = len(slots)
        position, quaternion, velocity = np.empty((k, 3)), np.empty((k, 4)), np.empty((k, 3))
        contact, at_rest = np.zeros(k, bool), np.zeros(k, bool)
        rule = self.settings.get("rest_rule")
        for row, slot in enumerate(slots):
            client, body = self._clients[slot], self._objects[slot]
            position[row], quaternion[row] = self._link_frame(client, body, -1, self._object_inertial)
            velocity[row] = p.getBaseVelocity(body, physicsClientId=client)[0]
            points = p.getContactPoints(self._hands[slot][0], body, physicsClientId=client)
            contact[row] = any(point[8] <= self.protocol.contact_distance_m for point in points)
            # Without a rule (v1, v2) never at rest: Bullet's multibodies do not sleep within a trial.
            if rule is not None:
                at_rest[row] = self._asleep(slot, rule, position[row], quaternion[row], bool(contact[row]))
        return SlotState(position, quaternion, velocity, contact, at_rest)

    def _asleep(self, slot: int, rule: dict, position: np.ndarray, quaternion: np.ndarray, contact: bool) -> bool:
        """Record this look; whether every look of the last ``quiet_s`` (:data:`REST_RULE`) touched the
        hand with the object within the rule's drift of its pose now."""
        now = self._steps_done[slot]
        looks = self._looks[slot]
        looks.append((now, position.copy(), quaternion.copy(), contact))
        # In whole steps, so the rule does not hang on float rounding of the step length.
        quiet_steps = round(rule["quiet_s"] / self.protocol.physics_dt_s)
        cos_half_drift = math.cos(math.radians(rule["drift_deg"]) / 2.0)
        for step, then_position, then_quaternion, then_contact in reversed(looks):
            still = (then_contact and float(np.linalg.norm(then_position - position)) < rule["drift_m"]
                     and abs(float(then_quaternion @ quaternion)) > cos_half_drift)
            if not still:
                return False
            if now - step >= quiet_steps:
                return True
        return False

    def _link_frame(self, client: int, body: int, link: int, inertial) -> tuple[np.ndarray, np.ndarray]:
        """(position, w-first quaternion) of a link frame; PyBullet reports a base by its inertial
        (centre of mass) frame, ``inertial`` being that frame in the link frame."""
        p = self._p
        if link >= 0:
            state = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)
            frame_position, frame_orientation = state[4], state[5]
        else:
            centre, orientation = p.getBasePositionAndOrientation(body, physicsClientId=client)
            frame_position, frame_orientation = p.multiplyTransforms(centre, orientation, *p.invertTransform(*inertial))
        x, y, z, w = frame_orientation
        return np.asarray(frame_position, np.float64), np.array([w, x, y, z])

    def body_poses(self, slot: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        p = self._p
        client = self._clients[slot]
        hand, _joints = self._hands[slot]
        poses = {"object": self._link_frame(client, self._objects[slot], -1, self._object_inertial)}
        palm_inertial = p.getDynamicsInfo(hand, -1, physicsClientId=client)[3:5]
        poses[p.getBodyInfo(hand, physicsClientId=client)[0].decode()] = self._link_frame(client, hand, -1, palm_inertial)
        for link in range(p.getNumJoints(hand, physicsClientId=client)):
            name = p.getJointInfo(hand, link, physicsClientId=client)[12].decode()
            poses[name] = self._link_frame(client, hand, link, None)
        return poses

    def park(self, slot: int) -> None:
        self._active[slot] = False

    def close(self) -> None:
        self._disconnect()
        self._tempdir.cleanup()


def _parts_obj(parts) -> str:
    """OBJ text with one ``o`` group per convex part (17 significant digits: the float64 vertices exactly)."""
    lines, offset = [], 1
    for index, (vertices, faces) in enumerate(parts):
        lines.append(f"o part_{index}")
        lines.extend(f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in vertices)
        lines.extend(f"f {a + offset} {b + offset} {c + offset}" for a, b, c in faces)
        offset += len(vertices)
    return "\n".join(lines) + "\n"


def _matrix_to_xyzw(matrix: np.ndarray) -> list[float]:
    from ugg.hand.rotations import matrix_to_quaternion

    w, x, y, z = matrix_to_quaternion(matrix)
    return [float(x), float(y), float(z), float(w)]
