"""SAPIEN 3 (CPU PhysX) backends of the gravity trial: ``sapien-gravity-v2`` (the default) and ``-v1``.

The engine settings these backend ids fix on top of the protocol are in
:data:`ENGINE_SETTINGS` (the same for both: the versions differ only in their
protocol, ``gravity-6dir-v2`` or ``-v1``); everything else is PhysX's default
(body damping linear 0, angular 0.05; no velocity or depenetration limits).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ugg.conventions import DIRECTIONS
from ugg.objects.instance import ObjectInstance
from workers.trials.backend import SlotEngine, SlotStart, SlotState, TrialBackend, register_backend
from workers.trials.protocol import GravityProtocolBase, GravityProtocolV1, GravityProtocolV2

#: Engine settings of ``sapien-gravity-v1`` and ``-v2`` (beyond the protocol's).
ENGINE_SETTINGS: dict = {
    "engine": "sapien-3 physx cpu",
    "solver": "TGS",
    "pcm": True,
    "friction_every_iteration": True,
    "ccd": False,
    "enhanced_determinism": False,  # each trial has a scene of its own: nothing to be independent of
    "bounce_threshold_m_s": 2.0,
    "restitution": 0.0,
    "cpu_workers": 0,  # the calling thread: one core per trial worker
    # Kinetic energy per unit mass (m²/s²) below which a body may sleep: PhysX's default, Isaac
    # Gym's too. A sleeping island's remaining steps change nothing, so early stop ends the trial
    # there. Against no sleeping (0) on the DexGraspNet sample: the same success labels, 99.9 %
    # of the direction labels, and 3.4x the trials per second.
    "sleep_threshold": 0.005,
}


@register_backend("sapien-gravity-v2", engine="sapien", current=True)
class SapienGravityBackend(TrialBackend):
    """Six-direction gravity trials in SAPIEN 3 on the CPU (PhysX TGS), DESIGN §4: ``sapien-gravity-v2``.

    Each direction of each candidate runs in a scene of its own (no renderer,
    ``sapien.Scene([PhysxCpuSystem()])``, gravity along the direction) holding the
    hand exported by ``ugg.hand.export`` as an articulation of the MJCF's ``DC_Hand`` capsules and boxes (one
    link per body under the palm, revolute joints with the MJCF limits, MJCF
    masses and inertias), root fixed at the grasp pose, gravity off on every
    link, joints position-driven (``drive_stiffness``, ``drive_damping``) from
    and towards the squeezed angles, no self-collision; and the object as one
    dynamic body of its convex parts at ``object_density_kg_m3``, friction
    ``friction`` on hand and object. The joints carry the MJCF's armature (and
    its damping, added to the drive's) where the protocol says so
    (``GravityProtocolV2.joint_dynamics``).

    Success conditions: those of :class:`~workers.trials.protocol.GravityProtocolBase`
    (the protocol is the task; both backends label by the same rules).
    """

    engine_settings = ENGINE_SETTINGS
    protocol_class = GravityProtocolV2

    def _make_engine(self) -> SlotEngine:
        return SapienEngine(self.protocol, self.slots, self.hand)


@register_backend("sapien-gravity-v1", engine="sapien", current=True)
class SapienGravityBackendV1(SapienGravityBackend):
    """``sapien-gravity-v1``: the same engine running ``gravity-6dir-v1`` (no joint armature, TGS 8/0).

    Success conditions: those of :class:`~workers.trials.protocol.GravityProtocolBase`.
    """

    protocol_class = GravityProtocolV1


class SapienEngine(SlotEngine):
    """``n_slots`` SAPIEN scenes, each built afresh for every trial; per slot, the object's body is
    cooked once per object and moved from scene to scene.

    Why a new scene per trial: a reused PhysX scene keeps state that no API
    resets (measured: after other trials, or after bodies slept, the same trial
    ended up to 1.5 mm elsewhere and about 5 % of direction labels flipped with
    the batch composition). A scene costs 0.04 ms and the hand from its parsed
    URDF builder about 1.5 ms, against tens of milliseconds of physics per
    direction, so every trial starts from exactly the same state and its labels
    depend on nothing but its inputs. The object body is the exception: cooking
    its convex parts cost 1.6 ms a direction (over a quarter of the time
    outside PhysX), and a body taken out of one scene and put into another at rest and
    awake gives the same label bytes, every column, on all 494 DexGraspNet
    sample grasps under both protocols as one built anew
    (``tests/workers/trials/test_sapien_reuse.py`` pins it on a few of them, in two orders).
    SAPIEN cannot do the same for the hand: moving an articulation's links to another scene
    segfaults, and ``clone_links`` orders the links differently.
    """

    def __init__(self, protocol: GravityProtocolBase, n_slots: int, hand):
        import sapien

        from ugg.hand.export import joint_permutation, physics_urdf, set_sapien_joint_dynamics

        physx = sapien.physx
        self._sapien = sapien
        self.hand = hand
        self._set_joint_dynamics = set_sapien_joint_dynamics
        self.protocol = protocol
        self.n_slots = n_slots
        self.material = physx.PhysxMaterial(protocol.friction, protocol.friction, ENGINE_SETTINGS["restitution"])
        loader = sapien.Scene([physx.PhysxCpuSystem()]).create_urdf_loader()
        loader.fix_root_link = True
        (self._hand_builder,), _, _ = loader.parse(str(physics_urdf(hand)))
        for link_builder in self._hand_builder.link_builders:
            # Same id group (g3) and a common ignore bit (g2): a hand's links never collide with each other.
            link_builder.collision_groups = [1, 1, 1, 1]
            for record in link_builder.collision_records:
                record.material = self.material
        probe = self._new_scene(direction=5)
        hand = self._build_hand(probe)
        self._qpos_order = joint_permutation(self.hand, (joint.name for joint in hand.active_joints))
        self._parts: list[np.ndarray] = []
        # Per slot, the object's (entity, body), cooked once per object and moved into each trial's scene.
        self._objects: list[tuple[object, object]] = []
        self._slots: list[_Trial | None] = [None] * n_slots

    def _new_scene(self, direction: int):
        """An empty scene with gravity along ``direction``, and SAPIEN's process-wide configs set
        to this protocol for the bodies and shapes built next (another engine in the process
        may have set its own since)."""
        physx = self._sapien.physx
        protocol = self.protocol
        physx.set_body_config(
            solver_position_iterations=protocol.solver_position_iterations,
            solver_velocity_iterations=protocol.solver_velocity_iterations,
            sleep_threshold=ENGINE_SETTINGS["sleep_threshold"],
        )
        physx.set_shape_config(contact_offset=protocol.contact_offset_m, rest_offset=protocol.rest_offset_m)
        physx.set_scene_config(
            gravity=(protocol.gravity_m_s2 * np.array(DIRECTIONS[direction])).astype(np.float32),
            bounce_threshold=ENGINE_SETTINGS["bounce_threshold_m_s"],
            enable_pcm=ENGINE_SETTINGS["pcm"],
            enable_tgs=ENGINE_SETTINGS["solver"] == "TGS",
            enable_ccd=ENGINE_SETTINGS["ccd"],
            enable_enhanced_determinism=ENGINE_SETTINGS["enhanced_determinism"],
            enable_friction_every_iteration=ENGINE_SETTINGS["friction_every_iteration"],
            cpu_workers=ENGINE_SETTINGS["cpu_workers"],
        )
        scene = self._sapien.Scene([physx.PhysxCpuSystem()])
        scene.set_timestep(protocol.physics_dt_s)
        return scene

    def _build_hand(self, scene):
        self._hand_builder.set_scene(scene)
        hand = self._hand_builder.build(fix_root_link=True)
        built = sum(len(link.collision_shapes) for link in hand.links)
        expected = len(self.hand.description.primitives)
        if built != expected:
            raise RuntimeError(f"SAPIEN built {built} of the hand's {expected} collision shapes")
        for link in hand.links:
            link.disable_gravity = True
        for joint in hand.active_joints:
            joint.set_drive_properties(self.protocol.drive_stiffness, self.protocol.drive_damping)
        dynamics = self.protocol.joint_dynamics()
        if dynamics.armature or dynamics.damping:
            self._set_joint_dynamics(self.hand, hand, armature=dynamics.armature, damping=dynamics.damping)
        return hand

    def _build_object(self):
        physx = self._sapien.physx
        body = physx.PhysxRigidDynamicComponent()
        for index, vertices in enumerate(self._parts):
            try:
                shape = physx.PhysxCollisionShapeConvexMesh(
                    vertices=vertices, scale=np.ones(3, np.float32), material=self.material
                )
            except RuntimeError as exc:  # cooking failed: refuse rather than drop the part
                raise RuntimeError(f"convex part {index} could not be cooked: {exc}") from exc
            shape.set_density(self.protocol.object_density_kg_m3)
            body.attach(shape)
        entity = self._sapien.Entity()
        entity.add_component(body)
        return entity, body

    def load_object(self, obj: ObjectInstance) -> None:
        self._release_all()
        self._parts = [np.ascontiguousarray(vertices, np.float32) for vertices, _ in obj.parts]
        # Cooked here, once per slot, so that a part that cannot be cooked fails the object, not
        # each trial, and no trial pays for cooking (see the class docstring).
        self._objects = []
        for _ in range(self.n_slots):
            entity, body = self._build_object()
            if len(body.collision_shapes) != len(obj.parts):
                raise RuntimeError(f"{obj.object_id}: {len(body.collision_shapes)} of {len(obj.parts)} convex parts attached")
            self._objects.append((entity, body))

    # ------------------------------------------------------------------ the slot contract

    def start(self, slot: int, start: SlotStart) -> None:
        sapien = self._sapien
        self._release(slot)
        scene = self._new_scene(start.direction)
        hand = self._build_hand(scene)
        hand.set_root_pose(sapien.Pose(start.palm_position, start.palm_quaternion))
        hand.set_qpos(start.joints[self._qpos_order].astype(np.float32))
        for joint, target in zip(hand.active_joints, start.joints[self._qpos_order]):
            joint.set_drive_target(float(target))
        # The object body enters the new scene in the state a newly built one has: at the object
        # frame's origin, at rest, awake (PhysX's wake counter reset, as on creation).
        entity, body = self._objects[slot]
        entity.pose = sapien.Pose()
        body.linear_velocity = np.zeros(3, np.float32)
        body.angular_velocity = np.zeros(3, np.float32)
        scene.add_entity(entity)
        body.wake_up()
        self._slots[slot] = _Trial(scene, hand, entity, body)

    def step(self, count: int) -> None:
        for trial in self._slots:
            if trial is not None:
                for _ in range(count):
                    trial.scene.step()

    def read(self, slots: Sequence[int]) -> SlotState:
        k = len(slots)
        position, quaternion, velocity = np.empty((k, 3)), np.empty((k, 4)), np.empty((k, 3))
        contact, at_rest = np.zeros(k, bool), np.zeros(k, bool)
        for row, slot in enumerate(slots):
            trial = self._slots[slot]
            pose = trial.entity.pose
            position[row], quaternion[row] = pose.p, pose.q
            velocity[row] = trial.body.linear_velocity
            contact[row] = self._touching(trial)
            # Asleep, object and hand stay put: the scene has nothing else that could wake them.
            at_rest[row] = trial.body.is_sleeping and trial.hand.links[0].sleeping
        return SlotState(position, quaternion, velocity, contact, at_rest)

    def _touching(self, trial: _Trial) -> bool:
        # The scene holds one hand and one object: any contact of the object is with the hand.
        limit = self.protocol.contact_distance_m
        for pair in trial.scene.get_contacts():
            if trial.body in pair.bodies and any(point.separation <= limit for point in pair.points):
                return True
        return False

    def park(self, slot: int) -> None:
        self._release(slot)

    def _release(self, slot: int) -> None:
        """Take the slot's object out of its trial's scene (the scene goes with the trial)."""
        trial = self._slots[slot]
        if trial is not None:
            trial.scene.remove_entity(trial.entity)
            self._slots[slot] = None

    def _release_all(self) -> None:
        for slot in range(self.n_slots):
            self._release(slot)

    def body_poses(self, slot: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        trial = self._slots[slot]
        poses = {link.name: (np.asarray(link.entity_pose.p, np.float64), np.asarray(link.entity_pose.q, np.float64))
                 for link in trial.hand.links}
        poses["object"] = (np.asarray(trial.entity.pose.p, np.float64), np.asarray(trial.entity.pose.q, np.float64))
        return poses

    def close(self) -> None:
        self._release_all()
        self._objects = []
        self._hand_builder = None


@dataclass
class _Trial:
    scene: object
    hand: object
    entity: object
    body: object
