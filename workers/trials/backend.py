"""The trial backend contract and the engine-independent trial loop.

A :class:`TrialBackend` labels candidates of one object: ``run(obj, poses)``
returns :class:`~workers.trials.labels.TrialLabels`. Everything that is protocol
rather than engine lives here, once, for both backends: input checks, the
squeeze and penetration (on the differentiable hand, :mod:`workers.trials.prepare`),
scheduling the six directions of every candidate onto the engine's slots, the
early-stop rule, the held/success rules, timing and crash containment.

An engine (:class:`SlotEngine`) is built once per backend and holds ``n_slots``
trials at a time, each a hand and the object that never interact with another
slot's. Every trial starts from exactly the same engine state whatever ran
before it, so a candidate's labels depend on nothing but the candidate and the
protocol: not on the batch it came in, the slot it got or the order of jobs.
"""

from __future__ import annotations

from ugg.errors import BadInput

import math
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ugg.conventions import DIRECTION_NAMES, DIRECTIONS
from ugg.objects.instance import ObjectInstance
from workers.trials.labels import N_DIRECTIONS, STATUS_OK, TrialLabels
from workers.trials.protocol import GravityProtocol, GravityProtocolBase


@dataclass(frozen=True)
class SlotStart:
    """One trial as an engine starts it, all in the scaled object frame.

    ``palm_position``/``palm_quaternion`` (w, x, y, z) place the fixed hand root;
    ``joints`` (22, rad) are both the initial joint angles and the drive targets;
    gravity acts along ``DIRECTIONS[direction]``.
    """

    palm_position: np.ndarray
    palm_quaternion: np.ndarray
    joints: np.ndarray
    direction: int


@dataclass(frozen=True)
class SlotState:
    """The object of some slots, each in its own trial's object frame (the object's pose at the start).

    ``position`` (k, 3) m and ``quaternion`` (k, 4, w first) of the object frame,
    ``velocity`` (k, 3) m/s of its centre of mass; ``contact`` (k,) whether any
    hand link touches the object with separation ≤ the protocol's
    ``contact_distance_m``; ``at_rest`` (k,) whether the engine guarantees that
    nothing in the slot moves again (PhysX: the object's island sleeps, and a
    slot holds nothing that could wake it).
    """

    position: np.ndarray
    quaternion: np.ndarray
    velocity: np.ndarray
    contact: np.ndarray
    at_rest: np.ndarray


class SlotEngine(ABC):
    """A physics scene of ``n_slots`` (hand, object) pairs that never interact with each other.

    Contract: ``start`` puts a trial in a slot from a state that is the same
    for every trial (poses, velocities, joint angles, drive targets, solver
    caches: whatever the engine keeps), so an outcome does not depend on what
    ran before; ``step(count)`` advances every started slot by ``count`` physics
    steps of the protocol; ``park`` frees a slot until its next ``start``.
    """

    n_slots: int

    @abstractmethod
    def load_object(self, obj: ObjectInstance) -> None:
        """Put ``obj`` (its convex parts, the protocol's density and friction) in every slot."""

    @abstractmethod
    def start(self, slot: int, start: SlotStart) -> None: ...

    @abstractmethod
    def step(self, count: int) -> None: ...

    @abstractmethod
    def read(self, slots: Sequence[int]) -> SlotState: ...

    @abstractmethod
    def park(self, slot: int) -> None: ...

    @abstractmethod
    def body_poses(self, slot: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """(position, quaternion w-first) in the trial's object frame of the object (key
        ``"object"``) and of every hand link frame (key: its name in ``hand.link_names``)."""

    def close(self) -> None:  # noqa: B027 - optional hook: engines without resources keep it
        """Release the engine's resources (the scene, a physics client)."""


@dataclass
class DirectionOutcome:
    """One direction of one candidate: the end state, or why it could not be measured."""

    contact: bool = False
    displacement_m: float = math.nan
    rotation_deg: float = math.nan
    wall_s: float = 0.0
    error: str | None = None


#: A trial job: (candidate row of the ``run`` call, direction index).
Job = tuple[int, int]

_GRAVITY_DIRECTIONS = np.array(DIRECTIONS)


@dataclass
class _Running:
    """A job in a slot: physics steps done and the wall time charged to it so far."""

    job: Job
    done: int = 0
    wall_s: float = 0.0


def direction_held(protocol: GravityProtocolBase, contact: bool, displacement_m: float) -> bool:
    """DESIGN §4: a direction holds when the hand touches the object at the end and it moved less
    than the threshold (a NaN displacement never holds)."""
    return bool(contact) and displacement_m < protocol.held_displacement_m


def rotation_angle_deg(quaternion: np.ndarray) -> float:
    """Angle (degrees, 0 to 180) of the rotation given by a (w, x, y, z) quaternion."""
    w = min(abs(float(quaternion[0])) / float(np.linalg.norm(quaternion)), 1.0)
    return math.degrees(2.0 * math.acos(w))


@dataclass(frozen=True)
class BackendEntry:
    """One registered backend: its versioned id, its engine's short name, the protocol id it runs, its
    class, and whether the short name resolves to it for that protocol (``current``)."""

    id: str
    engine: str
    protocol: str
    backend_class: type[TrialBackend]
    current: bool


#: Every registered backend by id, filled by :func:`register_backend` as the backend modules are
#: imported (``workers.trials.registry`` imports them); the one list the CLI, docs and errors read.
REGISTERED: dict[str, BackendEntry] = {}


def register_backend(backend_id: str, *, engine: str, current: bool = False):
    """Class decorator: register a :class:`TrialBackend` subclass under ``backend_id`` (which becomes its
    ``name``) for ``engine``; with ``current``, ``engine`` alone names it for its protocol version.

    ManiSkill's ``@register_env`` is the model: the class says its id once, where it is defined."""

    def register(backend_class: type[TrialBackend]) -> type[TrialBackend]:
        protocol = backend_class.protocol_class.PROTOCOL_ID
        if backend_id in REGISTERED:
            raise BadInput(f"trial backend {backend_id!r} is registered twice "
                             f"({REGISTERED[backend_id].backend_class.__qualname__}, {backend_class.__qualname__})")
        if current and any(e.current and (e.engine, e.protocol) == (engine, protocol) for e in REGISTERED.values()):
            raise BadInput(f"{engine!r} already has a current backend for {protocol!r}")
        backend_class.name = backend_id
        REGISTERED[backend_id] = BackendEntry(backend_id, engine, protocol, backend_class, current)
        return backend_class

    return register


class TrialBackend(ABC):
    """Labels grasp candidates of one object by the six-direction gravity trial.

    ``run(obj, poses)``: ``poses`` (n, hand.pose_dim) in ``obj``'s scaled object frame
    (``ugg.conventions`` layout) → :class:`TrialLabels` of n rows, in order.
    ``run`` raises only for a malformed call (wrong shape); a candidate that is
    non-finite, fails its preparation, raises in the engine or goes non-finite
    there gets its ``status`` set to the reason and ``success`` False, and the
    other candidates are labelled as usual.

    The engine is built on first use and reused across calls and objects.
    Subclasses are registered with :func:`register_backend` (which sets ``name``, the id recorded in
    the ``backend`` column) and set ``engine_settings`` (their fixed engine-specific settings) and
    ``protocol_class`` (the protocol version they run; another is refused) and
    implement :meth:`_make_engine`.
    """

    name: ClassVar[str]
    engine_settings: ClassVar[dict]
    protocol_class: ClassVar[type[GravityProtocolBase]] = GravityProtocol
    #: Trials an engine holds at once (stepped in turn). More slots pay off only where an engine
    #: steps several of them in one call; each backend says what suits it.
    default_slots: ClassVar[int] = 1

    def __init__(self, protocol: GravityProtocolBase | None = None, *, slots: int | None = None, hand: str = "shadow"):
        from ugg.hand.registry import get_hand

        #: The simulated hand (``ugg.hand.registry``): its export, joint dynamics and pose width.
        self.hand = get_hand(hand)
        self.protocol = protocol if protocol is not None else self.protocol_class()
        if type(self.protocol) is not self.protocol_class:
            raise BadInput(f"{type(self).__name__} runs {self.protocol_class.PROTOCOL_ID}, "
                             f"not {self.protocol.id} ({type(self.protocol).__name__})")
        self.slots = self.default_slots if slots is None else slots
        if self.slots < 1:
            raise BadInput(f"slots must be at least 1, got {self.slots}")
        self._engine: SlotEngine | None = None
        self._engine_object: ObjectInstance | None = None

    @abstractmethod
    def _make_engine(self) -> SlotEngine: ...

    # ------------------------------------------------------------------ engine life cycle

    def engine_for(self, obj: ObjectInstance) -> SlotEngine:
        """The backend's engine with ``obj`` loaded (built on first use, the object swapped when it changes)."""
        if self._engine is None:
            self._engine = self._make_engine()
            self._engine_object = None
        if self._engine_object is not obj:
            self._engine.load_object(obj)
            self._engine_object = obj
        return self._engine

    def _discard_engine(self) -> None:
        if self._engine is not None:
            try:
                self._engine.close()
            except Exception:  # a broken engine may fail to close too; it is dropped anyway
                pass
        self._engine = None
        self._engine_object = None

    def close(self) -> None:
        self._discard_engine()

    # ------------------------------------------------------------------ the contract

    def run(self, obj: ObjectInstance, poses: np.ndarray) -> TrialLabels:
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != self.hand.pose_dim:
            raise BadInput(f"poses must be (n, {self.hand.pose_dim}) for the {self.hand.id} hand, got {poses.shape}")
        n = len(poses)
        errors: list[str | None] = [None if np.isfinite(p).all() else "error: non-finite hand pose" for p in poses]
        usable = [i for i in range(n) if errors[i] is None]

        from workers.trials.prepare import prepare_candidates

        prepared = prepare_candidates(self.hand, obj, poses[usable], self.protocol)
        prep_wall = np.zeros(n)
        squeezed = np.full((n, self.hand.n_joints), np.nan)
        penetration = np.full(n, np.nan)
        pen_sum = np.full(n, np.nan)
        for row, i in enumerate(usable):
            errors[i] = prepared.error[row]
            squeezed[i] = prepared.squeezed_joints[row]
            penetration[i] = prepared.max_penetration_m[row]
            pen_sum[i] = prepared.pen_sum_m[row]
            prep_wall[i] = prepared.wall_s / max(len(usable), 1)

        starts = {
            (i, k): SlotStart(prepared.palm_position[row], prepared.palm_quaternion[row], prepared.squeezed_joints[row], k)
            for row, i in enumerate(usable)
            if errors[i] is None
            for k in range(N_DIRECTIONS)
        }
        outcomes = self._simulate(obj, starts)
        return self._labels(n, errors, squeezed, penetration, pen_sum, prep_wall, outcomes)

    # ------------------------------------------------------------------ scheduling

    def _simulate(self, obj: ObjectInstance, starts: dict[Job, SlotStart]) -> dict[Job, DirectionOutcome]:
        """Run every job. When the engine raises, it is rebuilt and each job that was in flight is
        retried alone, so the one that fails again is the culprit and the others get their labels."""
        outcomes: dict[Job, DirectionOutcome] = {}
        pending = deque(starts)
        while pending:
            running: dict[int, _Running] = {}
            try:
                engine = self.engine_for(obj)
            except Exception as exc:  # the object cannot be built: no job of it can run
                reason = f"error: object not loaded: {type(exc).__name__}: {exc}"
                outcomes.update({job: DirectionOutcome(error=reason) for job in pending})
                return outcomes
            try:
                self._run_jobs(engine, starts, pending, running, outcomes)
            except Exception:
                self._discard_engine()
                for job in [r.job for r in running.values()]:
                    try:
                        self._run_jobs(self.engine_for(obj), starts, deque([job]), {}, outcomes)
                    except Exception as exc:
                        self._discard_engine()
                        outcomes[job] = DirectionOutcome(error=f"error: {type(exc).__name__}: {exc}")
        return outcomes

    def _run_jobs(self, engine: SlotEngine, starts, pending: deque, running: dict, outcomes: dict) -> None:
        """Fill the slots from ``pending``, step, harvest finished or decided jobs, refill; until all done.

        ``running`` (slot → :class:`_Running`) is left as it was when an
        exception escapes, so the caller knows which jobs were in flight.
        """
        protocol = self.protocol
        total = protocol.physics_steps

        def steps_to_next_look(done: int) -> int:
            if protocol.early_stop:
                return min(total - done, protocol.early_stop_every_steps - done % protocol.early_stop_every_steps)
            return total - done

        def fill(slot: int) -> None:
            if pending:
                job = pending.popleft()
                running[slot] = _Running(job)
                engine.start(slot, starts[job])
            else:
                engine.park(slot)

        for slot in range(engine.n_slots):
            fill(slot)
        while running:
            count = min(steps_to_next_look(r.done) for r in running.values())
            tic = time.perf_counter()
            engine.step(count)
            slots = sorted(running)
            state = engine.read(slots)
            share = (time.perf_counter() - tic) / len(slots)
            for row, slot in enumerate(slots):
                current = running[slot]
                current.done += count
                current.wall_s += share
                outcome = self._judge(current, state, row)
                if outcome is not None:
                    outcomes[current.job] = outcome
                    del running[slot]
                    fill(slot)

    def _judge(self, current: _Running, state: SlotState, row: int) -> DirectionOutcome | None:
        """The outcome of a job whose result is known after ``current.done`` steps, else None."""
        protocol = self.protocol
        position, quaternion = state.position[row], state.quaternion[row]
        if not (np.isfinite(position).all() and np.isfinite(quaternion).all()):
            direction = DIRECTION_NAMES[current.job[1]]
            return DirectionOutcome(wall_s=current.wall_s, error=f"error: non-finite object state in direction {direction}")
        contact = bool(state.contact[row])
        gravity = _GRAVITY_DIRECTIONS[current.job[1]]
        # Out of contact, beyond the threshold along gravity and still falling: a free fall from
        # here only moves further along gravity, so the direction cannot end held.
        fallen = not contact and position @ gravity >= protocol.held_displacement_m and state.velocity[row] @ gravity > 0
        # At rest the remaining steps change nothing: the end state is the current one.
        decided = protocol.early_stop and (fallen or bool(state.at_rest[row]))
        if current.done < protocol.physics_steps and not decided:
            return None
        return DirectionOutcome(
            contact=contact,
            displacement_m=float(np.linalg.norm(position)),
            rotation_deg=rotation_angle_deg(quaternion),
            wall_s=current.wall_s,
        )

    # ------------------------------------------------------------------ labels

    def _labels(self, n, errors, squeezed, penetration, pen_sum, prep_wall, outcomes) -> TrialLabels:
        protocol = self.protocol
        contact = np.zeros((n, N_DIRECTIONS), bool)
        displacement = np.full((n, N_DIRECTIONS), np.nan)
        rotation = np.full((n, N_DIRECTIONS), np.nan)
        sim_time = prep_wall.copy()
        status = []
        for i in range(n):
            error = errors[i]
            for k in range(N_DIRECTIONS):
                outcome = outcomes.get((i, k))
                if outcome is None:
                    continue
                sim_time[i] += outcome.wall_s
                contact[i, k] = outcome.contact
                displacement[i, k] = outcome.displacement_m
                rotation[i, k] = outcome.rotation_deg
                if outcome.error is not None and error is None:
                    error = outcome.error
            status.append(STATUS_OK if error is None else error)
        ok = np.array([s == STATUS_OK for s in status], bool)
        held = np.array(
            [[ok[i] and direction_held(protocol, contact[i, k], displacement[i, k]) for k in range(N_DIRECTIONS)]
             for i in range(n)],
            dtype=bool,
        ).reshape(n, N_DIRECTIONS)
        penetration_ok = ok & (np.nan_to_num(penetration, nan=np.inf) < protocol.penetration_threshold_m)
        return TrialLabels(
            backend=self.name,
            protocol=protocol.id,
            protocol_params=protocol.to_json(),
            squeezed_qpos=squeezed.astype(np.float32),
            dir_contact=contact & ok[:, None],
            dir_held=held,
            dir_displacement_m=displacement.astype(np.float32),
            dir_rotation_deg=rotation.astype(np.float32),
            max_penetration_m=penetration.astype(np.float32),
            pen_sum_m=pen_sum.astype(np.float32),
            success=penetration_ok & held.any(axis=1),
            success_all6=penetration_ok & held.all(axis=1),
            sim_time_s=sim_time.astype(np.float32),
            status=tuple(status),
        )
