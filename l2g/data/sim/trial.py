"""One grasp trial in pybullet, the GPNet simulator's protocol (REFERENCE.md, "Trial").

A GraspSimulator keeps one pybullet DIRECT world per object (plane.urdf, the object, the
gripper parked 5 m up) and restores its saved initial state before every trial, so each
trial sees the fresh world the authors build per grasp, at a fraction of the cost. Trials
are independent: outcomes do not depend on the order of the grasps nor on what ran before
in the world (tests/test_sim.py checks it, bit for bit on the object's final pose).

Two modes, one physics (same world, gripper, drives, 240 Hz, 50 solver iterations):
- "faithful", the authors' procedure: place the open gripper and step once; a contact
  deeper than 2 mm with the ground, then with the object, is a start collision; close in
  1 mm steps of the commanded length from 84 mm to 1 mm, each run until both fingers move
  less than 1e-4 m per step; stop at the first length where both fingers touch the object
  and a finger contact is deeper than 3 mm (never: UNTOUCHED); lift the hand 5 cm along
  world z at 0.2 m/s until within 1e-4 m; SUCCESS if both fingers still touch the object,
  else FALLEN; 15000 steps on a closing step or on the lift: TIMEOUT.
- "fast", the same decisions with fewer steps (about 50 against about 245 for a full
  trial, none for a start collision); FastConfig lists each shortcut. It agrees with
  faithful on about 99% of the labels of antipodal candidates (bench.agreement).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np
import pybullet as pb
import pybullet_data

from l2g.data.sim import (
    COLLISION_GROUND,
    COLLISION_OBJECT,
    FALLEN,
    SUCCESS,
    TIMEOUT,
    UNTOUCHED,
)
from l2g.data.sim.gripper import (
    FINGER_FORCE,
    FINGER_JOINTS,
    FINGER_VELOCITY,
    HAND_FORCE,
    HAND_JOINTS,
    HAND_VELOCITY,
    LATERAL_FRICTION,
    ROLLING_FRICTION,
    SPINNING_FRICTION,
    gripper_urdf_path,
    hand_joint_targets,
    length_to_joint,
)
from l2g.grasp import sim_gripper_pose

MODES = ("fast", "faithful")

COLLISION_DEPTH = 0.002  # m, a start contact deeper than this is a collision
REACH_DEPTH = 0.003  # m, a finger contact deeper than this ends the closing
SETTLE = 1e-4  # per step, on the fingers' (position, quaternion) as the authors compare
MAX_STEPS = 15000  # per closing step and for the lift, then TIMEOUT
LIFT = 0.05  # m, along world z
LIFT_TOLERANCE = 1e-4  # m
LENGTHS = tuple(round(0.084 - 0.001 * i, 3) for i in range(84))  # commanded, 84 .. 1 mm
CLOSED = length_to_joint(LENGTHS[-1])  # the fingers' joint target at the last length
REACH_SLACK = 0.005  # m, an object farther than the fingers' travel plus this is out of reach
PARK_Z = 5.0  # m, the gripper's z joint in the saved state: far from everything
FAR = 50.0  # m, where _restore moves the object (up) and the gripper (down)

HAND = tuple(range(len(HAND_JOINTS)))
LEFT, RIGHT = len(HAND_JOINTS), len(HAND_JOINTS) + 1
FINGERS = (LEFT, RIGHT)
assert len(FINGER_JOINTS) == len(FINGERS)


class _Timeout(Exception):
    """A closing step or the lift ran past its step cap."""


@dataclass(frozen=True)
class FastConfig:
    """The fast mode's shortcuts, each measured against faithful (bench.agreement).

    approach_margin: while neither finger touches the object, the fingers jump (joint
        reset, at rest) to this far short of it instead of travelling there [m]; a grasp
        whose fingers cannot reach the object at all is UNTOUCHED with no step.
    push_velocity: the velocity limit of the one continuous close that runs until both
        fingers touch (faithful creeps at about 0.03 m/s) [m/s].
    close_steps: step budget of that close, then UNTOUCHED.
    stall: both fingers moving less than this per step end that close: UNTOUCHED [m].
    squeeze_lead: once both fingers touch, faithful's 1 mm steps take over, from the first
        commanded length whose target is this far past the fingers (faithful's fingers lag
        its target by 0.8 to 1.2 mm), so the squeeze and the held target are faithful's [m].
    settle_steps: step cap of each of those steps, then TIMEOUT (faithful: 15000).
    lift_gain: position gain of the z joint in the lift; 1 removes the slow approach of
        pybullet's default 0.1 to the last 1e-4 m (about 30 steps) at the same 0.2 m/s.
    lift_steps: step budget of the lift, then TIMEOUT (faithful: 15000).
    decide_step, decide_fall, decide_creep: at this lift step the outcome is decided when it
        is plain: the object has slipped more than decide_fall relative to the hand (left
        behind: FALLEN), or both fingers touch it, it is off the table and it slips slower
        than decide_creep per step (SUCCESS); otherwise the lift runs to its end. 0 turns
        the early decision off. [step, m, m/step]
    """

    approach_margin: float = 0.002
    push_velocity: float = 0.12
    close_steps: int = 1000
    stall: float = 1e-6
    squeeze_lead: float = 0.001
    settle_steps: int = 1000
    lift_gain: float = 1.0
    lift_steps: int = 1000
    decide_step: int = 20
    decide_fall: float = 0.005
    decide_creep: float = 5e-5


class GraspSimulator:
    """One object's persistent world; `run` labels batches of grasp poses.

    urdf_path: the object's URDF (l2g.data.objects.urdf), resting on z = 0 in the world frame.
    mode: "fast" or "faithful" (module docstring).
    fast: the fast mode's knobs (FastConfig defaults when None).
    gripper_urdf: the gripper model (l2g.data.sim.gripper.gripper_urdf_path() when None).

    After `run`, `trial_seconds` (G,) and `trial_steps` (G,) hold each trial's wall time and
    simulation steps (bench.py reads them).
    """

    def __init__(
        self,
        urdf_path: str | os.PathLike,
        mode: str = "fast",
        fast: FastConfig | None = None,
        gripper_urdf: str | os.PathLike | None = None,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if not os.path.isfile(urdf_path):
            raise FileNotFoundError(f"object URDF {urdf_path} does not exist")
        self.mode = mode
        self.fast = fast or FastConfig()
        self.urdf_path = str(urdf_path)
        self.client: int | None = None
        cid = pb.connect(pb.DIRECT)
        self.client = cid
        # Sorted overlapping pairs: the solver order, hence the result, does not depend on
        # the order in which pairs were found.
        pb.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=cid)
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
        pb.setGravity(0, 0, -9.8, physicsClientId=cid)
        self.plane = pb.loadURDF("plane.urdf", physicsClientId=cid)
        self.object = pb.loadURDF(self.urdf_path, physicsClientId=cid)
        # restoreState does not restore sleeping; no sleeping keeps trials independent.
        pb.changeDynamics(
            self.object,
            -1,
            activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING,
            physicsClientId=cid,
        )
        gripper = str(gripper_urdf or gripper_urdf_path())
        self.gripper = pb.loadURDF(gripper, useFixedBase=True, physicsClientId=cid)
        for link in FINGERS:
            pb.changeDynamics(
                self.gripper,
                link,
                lateralFriction=LATERAL_FRICTION,
                spinningFriction=SPINNING_FRICTION,
                rollingFriction=ROLLING_FRICTION,
                physicsClientId=cid,
            )
        for j, value in zip(HAND + FINGERS, (0, 0, PARK_Z, 0, 0, 0, 0, 0), strict=True):
            pb.resetJointState(self.gripper, j, value, 0.0, physicsClientId=cid)
        self.state = pb.saveState(physicsClientId=cid)
        self._stepped = False  # stepped since the last restore
        self.steps = 0  # simulation steps of the current trial
        self.trial_seconds = np.zeros(0)
        self.trial_steps = np.zeros(0, dtype=np.int64)

    def close(self) -> None:
        """Disconnect the world (also done when the simulator is garbage collected)."""
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def __enter__(self) -> GraspSimulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: pybullet may be gone already
            pass

    def run(self, centres: np.ndarray, quats_wxyz: np.ndarray) -> np.ndarray:
        """Label grasps: (G,3) centres [m] and (G,4) quaternions (w,x,y,z) -> (G,) int8.

        Outcome codes are l2g.data.sim's. The grasp width is not an input: as the authors', the
        gripper always starts fully open; the 15 mm offset is l2g.grasp.sim_gripper_pose's.
        """
        positions, quats_xyzw = sim_gripper_pose(
            np.reshape(centres, (-1, 3)), np.reshape(quats_wxyz, (-1, 4))
        )
        targets = hand_joint_targets(positions, quats_xyzw)
        outcomes = np.zeros(len(targets), dtype=np.int8)
        self.trial_seconds = np.zeros(len(targets))
        self.trial_steps = np.zeros(len(targets), dtype=np.int64)
        for i, hand in enumerate(targets):
            start = time.perf_counter()
            outcomes[i] = self.trial(hand)
            self.trial_seconds[i] = time.perf_counter() - start
            self.trial_steps[i] = self.steps
        return outcomes

    def trial(self, hand: np.ndarray) -> int:
        """One trial from the hand's six joint targets (x, y, z, yaw, pitch, roll)."""
        self.steps = 0
        try:
            return self._faithful(hand) if self.mode == "faithful" else self._fast(hand)
        except _Timeout:
            return TIMEOUT

    # ---- the two procedures ----

    def _faithful(self, hand: np.ndarray) -> int:
        self._start(hand)
        self._step()
        if self._deepest_contact(self.plane) < -COLLISION_DEPTH:
            return COLLISION_GROUND
        if self._deepest_contact(self.object) < -COLLISION_DEPTH:
            return COLLISION_OBJECT
        reached = self._squeeze(LENGTHS, MAX_STEPS)
        if reached is None:
            return UNTOUCHED
        return self._lift(
            hand, length_to_joint(LENGTHS[reached]), MAX_STEPS, gain=0.1, decide_step=0
        )

    def _fast(self, hand: np.ndarray) -> int:
        cfg = self.fast
        # Start collisions from closest points at the pose, before any step. The verdict is
        # faithful's: its one step reads the contacts found at the same pose.
        self._pose_hand(hand)
        if self._deepest_closest(self.plane) < -COLLISION_DEPTH:
            return COLLISION_GROUND
        if self._deepest_closest(self.object) < -COLLISION_DEPTH:
            return COLLISION_OBJECT
        if self._finger_gap(CLOSED + REACH_SLACK) > CLOSED + REACH_SLACK:
            return UNTOUCHED  # neither finger can reach the object, so nothing moves it
        self._start(hand)
        self._step()  # as faithful; besides, contact points read before a step are stale
        if self._close_until_both_touch() is None:
            return UNTOUCHED
        lead = float(np.mean(self._finger_positions())) + cfg.squeeze_lead
        # The first length whose target is `lead` past the fingers, odd in mm: faithful's
        # steps alternate a long settle on odd lengths and one step on even ones, and its
        # reach at the last lengths depends on that phase.
        first = next(
            (i for i, length in enumerate(LENGTHS) if length_to_joint(length) >= lead and i % 2),
            len(LENGTHS) - 1,
        )
        if self._fingers_reach():
            reached = first
        else:
            reached = self._squeeze(LENGTHS[first:], cfg.settle_steps)
            if reached is None:
                return UNTOUCHED
            reached += first
        return self._lift(
            hand,
            length_to_joint(LENGTHS[reached]),
            cfg.lift_steps,
            gain=cfg.lift_gain,
            decide_step=cfg.decide_step,
        )

    # ---- phases ----

    def _close_until_both_touch(self) -> bool | None:
        """The fast close: jump through free travel, push at push_velocity; None: untouched."""
        cfg = self.fast
        self._drive_fingers(CLOSED, cfg.push_velocity)
        prev = self._finger_positions()
        for _ in range(cfg.close_steps):
            left, right = self._finger_contacts()
            if left and right:
                return True
            if not left and not right:
                gap = self._finger_gap(CLOSED - prev.min() + REACH_SLACK)
                if gap > cfg.approach_margin:
                    prev = np.minimum(prev + gap - cfg.approach_margin, CLOSED)
                    for j, value in zip(FINGERS, prev, strict=True):
                        pb.resetJointState(
                            self.gripper, j, float(value), 0.0, physicsClientId=self.client
                        )
                    if np.all(prev >= CLOSED):
                        return None
            self._step()
            now = self._finger_positions()
            stopped = np.all(np.abs(now - prev) < cfg.stall) or np.all(now > CLOSED - 1e-4)
            if stopped and not self._fingers_touch():
                return None
            prev = now
        return None

    def _squeeze(self, lengths: tuple[float, ...], max_steps: int) -> int | None:
        """Faithful's closing steps over `lengths`: the index of the one that reaches, or None.

        Raises _Timeout when a step does not settle within max_steps.
        """
        for i, length in enumerate(lengths):
            self._settle(length_to_joint(length), max_steps)
            if self._fingers_reach():
                return i
        return None

    def _settle(self, target: float, max_steps: int) -> None:
        """One closing step: drive the fingers to `target` until both settle (or _Timeout)."""
        self._drive_fingers(target, FINGER_VELOCITY)
        prev = self._finger_poses()
        for _ in range(max_steps):
            self._step()
            now = self._finger_poses()
            if np.all(np.linalg.norm(now - prev, axis=1) < SETTLE):
                return
            prev = now
        raise _Timeout

    def _lift(
        self, hand: np.ndarray, finger_target: float, max_steps: int, gain: float, decide_step: int
    ) -> int:
        """Lift 5 cm along world z, fingers held at `finger_target`; the outcome."""
        cid, cfg = self.client, self.fast
        z_goal = float(hand[2]) + LIFT
        self._drive_fingers(finger_target, FINGER_VELOCITY)
        pb.setJointMotorControl2(
            self.gripper,
            HAND[2],
            pb.POSITION_CONTROL,
            targetPosition=z_goal,
            force=HAND_FORCE,
            maxVelocity=HAND_VELOCITY,
            positionGain=gain,
            physicsClientId=cid,
        )
        origin = self._slip_origin()
        earlier = 0.0
        for step in range(1, max_steps + 1):
            self._step()
            z = pb.getJointState(self.gripper, HAND[2], physicsClientId=cid)[0]
            if abs(z - z_goal) < LIFT_TOLERANCE:
                return SUCCESS if self._fingers_touch() else FALLEN
            if decide_step and step == decide_step - 5:
                earlier = self._slip(origin)
            elif decide_step and step == decide_step:
                slip = self._slip(origin)
                if slip > cfg.decide_fall:
                    return FALLEN
                if (
                    (slip - earlier) / 5 < cfg.decide_creep
                    and self._fingers_touch()
                    and not pb.getContactPoints(self.object, self.plane, physicsClientId=cid)
                ):
                    return SUCCESS
        raise _Timeout

    # ---- world access ----

    def _restore(self) -> None:
        """Back to the saved initial state, contact caches included.

        restoreState alone leaves the contact manifolds of the last trial (and the impulses
        that warm-start the solver) in place, so a trial after one that left the object on
        the table would differ from the same trial in a fresh world. Moving the object and
        the gripper apart and off the table first lets collision detection drop them all.
        """
        cid = self.client
        if self._stepped:
            pb.resetBasePositionAndOrientation(
                self.object, (0, 0, FAR), (0, 0, 0, 1), physicsClientId=cid
            )
            pb.resetJointState(self.gripper, HAND[2], -FAR, 0.0, physicsClientId=cid)
            pb.performCollisionDetection(physicsClientId=cid)
            self._stepped = False
        pb.restoreState(self.state, physicsClientId=cid)

    def _pose_hand(self, hand: np.ndarray) -> None:
        """The hand at its pose, fingers open, nothing stepped: enough for closest points."""
        if self._stepped:
            self._restore()
        for j in HAND:
            pb.resetJointState(self.gripper, j, float(hand[j]), 0.0, physicsClientId=self.client)

    def _start(self, hand: np.ndarray) -> None:
        """The initial world, the hand at its pose, all drives on: the start of a trial."""
        cid = self.client
        self._restore()
        for j in HAND:
            pb.resetJointState(self.gripper, j, float(hand[j]), 0.0, physicsClientId=cid)
            pb.setJointMotorControl2(
                self.gripper,
                j,
                pb.POSITION_CONTROL,
                targetPosition=float(hand[j]),
                force=HAND_FORCE,
                maxVelocity=HAND_VELOCITY,
                physicsClientId=cid,
            )
        self._drive_fingers(0.0, FINGER_VELOCITY)

    def _drive_fingers(self, target: float, velocity: float) -> None:
        for j in FINGERS:
            pb.setJointMotorControl2(
                self.gripper,
                j,
                pb.POSITION_CONTROL,
                targetPosition=target,
                force=FINGER_FORCE,
                maxVelocity=velocity,
                physicsClientId=self.client,
            )

    def _step(self) -> None:
        pb.stepSimulation(physicsClientId=self.client)
        self._stepped = True
        self.steps += 1

    def _deepest_contact(self, body: int) -> float:
        points = pb.getContactPoints(self.gripper, body, physicsClientId=self.client)
        return min((c[8] for c in points), default=np.inf)

    def _deepest_closest(self, body: int) -> float:
        points = pb.getClosestPoints(self.gripper, body, 0.0, physicsClientId=self.client)
        return min((c[8] for c in points), default=np.inf)

    def _finger_gap(self, limit: float) -> float:
        """Distance from the nearer finger to the object (inf beyond `limit`) [m]."""
        points = pb.getClosestPoints(self.gripper, self.object, limit, physicsClientId=self.client)
        return min((c[8] for c in points if c[3] in FINGERS), default=np.inf)

    def _finger_contacts(self) -> tuple[tuple, tuple]:
        cid = self.client
        return (
            pb.getContactPoints(self.gripper, self.object, LEFT, physicsClientId=cid),
            pb.getContactPoints(self.gripper, self.object, RIGHT, physicsClientId=cid),
        )

    def _fingers_touch(self) -> bool:
        left, right = self._finger_contacts()
        return bool(left and right)

    def _fingers_reach(self) -> bool:
        """Both fingers touch the object and some finger contact is deeper than 3 mm."""
        left, right = self._finger_contacts()
        return bool(left and right) and min(c[8] for c in left + right) < -REACH_DEPTH

    def _finger_positions(self) -> np.ndarray:
        states = pb.getJointStates(self.gripper, FINGERS, physicsClientId=self.client)
        return np.array([states[0][0], states[1][0]])

    def _finger_poses(self) -> np.ndarray:
        """(2, 7) the fingers' link (COM) positions and quaternions, as the authors compare."""
        states = pb.getLinkStates(self.gripper, FINGERS, physicsClientId=self.client)
        return np.array([s[0] + s[1] for s in states])

    def _slip_origin(self) -> np.ndarray:
        """Object position minus the hand's z: constant while the object rides along."""
        cid = self.client
        position = pb.getBasePositionAndOrientation(self.object, physicsClientId=cid)[0]
        z = pb.getJointState(self.gripper, HAND[2], physicsClientId=cid)[0]
        return np.array(position) - np.array([0.0, 0.0, z])

    def _slip(self, origin: np.ndarray) -> float:
        """How far the object has moved relative to the hand since `origin` [m]."""
        return float(np.linalg.norm(self._slip_origin() - origin))
