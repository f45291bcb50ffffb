"""The simulated UR controller: ur_rtde's control/receive/IO/dashboard calls in simulated time.

The arm moves only through its six joint motors (PyBullet POSITION_CONTROL with the UR5's torque
limits and a velocity feed-forward); nothing is teleported after construction. One control period
(``dt``, 2 ms) = ``substeps`` physics steps. ``waitPeriod``/``step_period`` advance simulated time.

Faults, like the real controller:
- a command with NaN/inf or the wrong length, or a moveJ/speedJ speed/acceleration beyond ur_rtde's
  caps, is refused (``CommandRejected``) and nothing moves;
- a joint target beyond the position limits, a servoJ step that needs more than the joint speed
  limit, or contact between the arm (gripper included) and the static scene above
  ``collision_force`` puts the robot in a protective stop: it holds where it is and every motion
  command raises ``ProtectiveStop`` until ``unlockProtectiveStop`` (refused during the first 5 s,
  as on the controller).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import pybullet as p

from drivers import profile
from drivers.interface import (
    PROTECTIVE_STOP_UNLOCK_DELAY,
    ROBOT_MODE_RUNNING,
    SAFETY_MODE_NORMAL,
    SAFETY_MODE_PROTECTIVE_STOP,
    CommandRejected,
    ProtectiveStop,
)
from drivers.pybullet.motion import Trapezoid, ramp_velocity
from drivers.pybullet.spec import SimCellSpec

UR_RTDE_MAX_JOINT_SPEED = 3.14  # rad/s, ur_rtde's client-side cap for moveJ/speedJ
UR_RTDE_MAX_JOINT_ACCELERATION = 40.0  # rad/s^2
POSITION_GAIN = 0.6  # PyBullet motor gains (dimensionless, per physics step), tuned for 1 kHz physics
VELOCITY_GAIN = 1.0
SETTLE_TOLERANCE = 1e-4  # rad: a blocking move returns when every joint is this close to its target
IK_POSITION_TOLERANCE = 1e-3  # m: a moveL goal the IK solution's TCP misses by more is out of reach (refused)
IK_ROTATION_TOLERANCE = 1e-2  # rad: the same for the TCP's orientation
SETTLE_TIMEOUT = 2.0  # s


def _vec6(name: str, v) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (6,):
        raise CommandRejected(f"{name} must have 6 values, got {a.shape[0]}")
    if not np.all(np.isfinite(a)):
        raise CommandRejected(f"{name} must be finite, got {a.tolist()}")
    return a


def axis_angle_from_quaternion(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    """Rotation vector (rad) of a unit quaternion (x, y, z, w)."""
    qv = np.array([qx, qy, qz])
    s = float(np.linalg.norm(qv))
    if s < 1e-12:
        return np.zeros(3)
    angle = 2.0 * np.arctan2(s, qw)
    if angle > np.pi:
        angle -= 2 * np.pi
    return qv / s * angle


def quaternion_from_axis_angle(r) -> tuple[float, float, float, float]:
    r = np.asarray(r, dtype=float)
    angle = float(np.linalg.norm(r))
    if angle < 1e-12:
        return (0.0, 0.0, 0.0, 1.0)
    axis = r / angle
    s = np.sin(angle / 2)
    return (axis[0] * s, axis[1] * s, axis[2] * s, float(np.cos(angle / 2)))


class SimRobot:
    """A UR5 controller in simulation with ur_rtde's method names (control, receive, IO, dashboard)."""

    def __init__(self, client: int, body: int, spec: SimCellSpec, joints: list[int], tcp_link: int,
                 arm_links: list[int], scene_bodies: Callable[[], list[int]]):
        self._c, self._body, self._spec = client, body, spec
        self._joints, self._tcp, self._arm_links, self._scene_bodies = joints, tcp_link, arm_links, scene_bodies
        self._qmin = np.array(spec.joint_position_min)
        self._qmax = np.array(spec.joint_position_max)
        self._vmax = np.array(spec.joint_velocity_max)
        self._tmax = np.array(spec.joint_torque_max)
        self.dt = spec.dt
        self.time = 0.0  # s of simulated time
        self._pre_period: list[Callable[[float], None]] = []
        self._pre_substep: list[Callable[[], None]] = []
        self._post_period: list[Callable[[float], None]] = []
        q = np.array([s[0] for s in p.getJointStates(body, joints, physicsClientId=client)])
        self._target_q, self._target_qd = q.copy(), np.zeros(6)
        self._mode = "hold"  # hold | servo | speed | move | stop
        self._servo_until = 0.0
        self._speed_cmd = np.zeros(6)
        self._accel = 10.0
        self._move: Trapezoid | None = None
        self._move_t0 = 0.0
        self._linear = None
        self._stopped_at: float | None = None
        self._stop_reason = ""
        self._outputs = {"standard": [False] * 8, "tool": [False] * 2}
        self._inputs = {"standard": [False] * 8, "tool": [False] * 2}  # driven by the cell's wiring
        self._exempt: set[tuple[int, int]] = set()
        self._connected = True
        self._apply_targets(self._target_q, np.zeros(6))

    # ---------------------------------------------------------------- hooks for the cell
    def add_pre_period_hook(self, fn: Callable[[float], None]) -> None:
        """Called at the start of each period with the simulated time (s) (the gripper uses it)."""
        self._pre_period.append(fn)

    def add_pre_substep_hook(self, fn: Callable[[], None]) -> None:
        """Called before each physics step (aerodynamic drag uses it)."""
        self._pre_substep.append(fn)

    def add_post_period_hook(self, fn: Callable[[float], None]) -> None:
        self._post_period.append(fn)

    # ---------------------------------------------------------------- time
    def step_period(self) -> None:
        """Advance the cell by one control period: next joint target, physics, fault checks."""
        prev_q = self._target_q.copy()
        q, qd = self._next_target()
        for fn in self._pre_period:
            fn(self.time)
        n = self._spec.substeps
        prof = profile.ACTIVE
        if prof is not None:  # CPU clock, then wall clock (drivers.profile)
            c0 = time.thread_time()
            w0 = time.perf_counter()
        for i in range(1, n + 1):
            self._apply_targets(prev_q + (q - prev_q) * (i / n), qd)
            for fn in self._pre_substep:
                fn()
            p.stepSimulation(physicsClientId=self._c)
        self._target_q, self._target_qd = q, qd
        self.time += self.dt
        if prof is not None:
            c1 = time.thread_time()
            w1 = time.perf_counter()
            self._check_collisions()
            c2 = time.thread_time()
            w2 = time.perf_counter()
            prof.add("physics", w1 - w0, c1 - c0, n)
            prof.add("contacts", w2 - w1, c2 - c1)
        else:
            self._check_collisions()
        for fn in self._post_period:
            fn(self.time)

    def initPeriod(self) -> float:
        return self.time

    def waitPeriod(self, t_cycle_start: float) -> None:
        """Advance simulated time to one period after ``t_cycle_start``."""
        while self.time < t_cycle_start + self.dt - 1e-12:
            self.step_period()

    def getStepTime(self) -> float:
        return self.dt

    def wait(self, seconds: float) -> None:
        """Let ``seconds`` of simulated time pass (the current motion continues)."""
        for _ in range(int(round(seconds / self.dt))):
            self.step_period()

    # ---------------------------------------------------------------- control
    def _require_running(self) -> None:
        if self._stopped_at is not None:
            raise ProtectiveStop(f"robot is in a protective stop ({self._stop_reason}); "
                                 f"call unlockProtectiveStop() after {PROTECTIVE_STOP_UNLOCK_DELAY:.0f} s")

    def _check_limits(self, q: np.ndarray, what: str) -> None:
        bad = (q < self._qmin) | (q > self._qmax)
        if np.any(bad):
            j = int(np.argmax(bad))
            self._protective_stop(f"{what}: joint {j} target {q[j]:.4f} rad beyond its limits "
                                  f"[{self._qmin[j]:.4f}, {self._qmax[j]:.4f}]")
            raise ProtectiveStop(self._stop_reason)

    @staticmethod
    def _check_speed_accel(speed: float, acceleration: float) -> None:
        if not (np.isfinite(speed) and 0 < speed <= UR_RTDE_MAX_JOINT_SPEED):
            raise CommandRejected(f"speed {speed} rad/s must be in (0, {UR_RTDE_MAX_JOINT_SPEED}]")
        if not (np.isfinite(acceleration) and 0 < acceleration <= UR_RTDE_MAX_JOINT_ACCELERATION):
            raise CommandRejected(f"acceleration {acceleration} rad/s^2 must be in "
                                  f"(0, {UR_RTDE_MAX_JOINT_ACCELERATION}]")

    def moveJ(self, q, speed: float = 1.05, acceleration: float = 1.4, asynchronous: bool = False) -> None:
        """Trapezoidal joint move to ``q`` (rad) at ``speed`` (rad/s) and ``acceleration`` (rad/s^2)."""
        q = _vec6("moveJ target", q)
        self._check_speed_accel(speed, acceleration)
        self._require_running()
        self._check_limits(q, "moveJ")
        self._move = Trapezoid(self._target_q.copy(), q, speed, acceleration)
        self._move_t0, self._linear, self._mode = self.time, None, "move"
        if not asynchronous:
            self._wait_move_done(q)

    def moveL(self, pose, speed: float = 0.25, acceleration: float = 1.2, asynchronous: bool = False) -> None:
        """Straight-line TCP move to ``pose`` [x, y, z, rx, ry, rz] (m, rad) at ``speed`` (m/s)."""
        pose = _vec6("moveL pose", pose)
        if not (np.isfinite(speed) and 0 < speed <= 3.0):
            raise CommandRejected(f"moveL speed {speed} m/s must be in (0, 3]")
        if not (np.isfinite(acceleration) and 0 < acceleration <= 150.0):
            raise CommandRejected(f"moveL acceleration {acceleration} m/s^2 must be in (0, 150]")
        self._require_running()
        start = np.array(self.getActualTCPPose())
        q_goal = self._ik(pose, self._target_q)
        self._check_limits(q_goal, "moveL")
        miss, turn = self._tcp_miss(q_goal, pose)
        if miss > IK_POSITION_TOLERANCE or turn > IK_ROTATION_TOLERANCE:
            raise CommandRejected(f"moveL pose {np.round(pose, 4).tolist()} is out of reach: the nearest joint "
                                  f"solution puts the TCP {miss * 1e3:.1f} mm and {np.degrees(turn):.2f} deg from it "
                                  f"(tolerance {IK_POSITION_TOLERANCE * 1e3:.0f} mm, "
                                  f"{np.degrees(IK_ROTATION_TOLERANCE):.2f} deg); nothing moved")
        length = float(np.linalg.norm(pose[:3] - start[:3]))
        self._linear = (start, pose, Trapezoid(np.zeros(6), np.full(6, max(length, 1e-9)), speed, acceleration))
        self._move = None
        self._move_t0, self._mode = self.time, "move"
        if not asynchronous:
            self._wait_move_done(q_goal)

    def _wait_move_done(self, q_goal: np.ndarray) -> None:
        while self._mode == "move":
            self.step_period()
            if self._stopped_at is not None:
                raise ProtectiveStop(self._stop_reason)
        t_end = self.time + SETTLE_TIMEOUT
        while self.time < t_end and np.max(np.abs(np.array(self.getActualQ()) - self._target_q)) > SETTLE_TOLERANCE:
            self.step_period()

    def servoJ(self, q, speed: float, acceleration: float, time: float, lookahead_time: float, gain: float) -> None:
        """Stream one joint target (rad) to be reached in ``time`` s. ``speed``/``acceleration`` unused.

        lookahead_time in [0.03, 0.2] s and gain in [100, 2000] are checked as ur_rtde does; the simulated
        servo tracks the target with velocity feed-forward (no look-ahead filter, so no lag).
        """
        q = _vec6("servoJ target", q)
        if not 0.03 <= lookahead_time <= 0.2:
            raise CommandRejected(f"servoJ lookahead_time {lookahead_time} s must be in [0.03, 0.2]")
        if not 100 <= gain <= 2000:
            raise CommandRejected(f"servoJ gain {gain} must be in [100, 2000]")
        if not (np.isfinite(time) and time >= 0):
            raise CommandRejected(f"servoJ time {time} s must be finite and >= 0")
        self._require_running()
        self._check_limits(q, "servoJ")
        period = max(time, self.dt)
        base = self._target_q
        speed_needed = np.abs(q - base) / period
        over = speed_needed > self._vmax * 1.05
        if np.any(over):
            j = int(np.argmax(over))
            self._protective_stop(f"servoJ: joint {j} step {q[j] - base[j]:.4f} rad in {period:.4f} s needs "
                                  f"{speed_needed[j]:.3f} rad/s, beyond its limit {self._vmax[j]:.3f} rad/s")
            raise ProtectiveStop(self._stop_reason)
        self._servo_q, self._servo_qd = q, (q - base) / period
        self._servo_until = self.time + period
        self._mode = "servo"

    def speedJ(self, qd, acceleration: float = 0.5, time: float = 0.0) -> None:
        """Accelerate to joint velocities ``qd`` (rad/s) at ``acceleration`` (rad/s^2); non-blocking."""
        qd = _vec6("speedJ velocity", qd)
        over = np.abs(qd) > UR_RTDE_MAX_JOINT_SPEED
        if np.any(over):
            j = int(np.argmax(over))
            raise CommandRejected(f"speedJ: joint {j} velocity {qd[j]} rad/s beyond {UR_RTDE_MAX_JOINT_SPEED}")
        if not (np.isfinite(acceleration) and 0 < acceleration <= UR_RTDE_MAX_JOINT_ACCELERATION):
            raise CommandRejected(f"speedJ acceleration {acceleration} rad/s^2 must be in (0, 40]")
        self._require_running()
        self._speed_cmd, self._accel, self._mode = qd, float(acceleration), "speed"

    def _stop(self, a: float) -> None:
        if not (np.isfinite(a) and a > 0):
            raise CommandRejected(f"deceleration {a} rad/s^2 must be finite and > 0")
        if self._mode != "hold":
            self._accel, self._mode = float(a), "stop"

    def servoStop(self, a: float = 10.0) -> None:
        self._stop(a)

    def speedStop(self, a: float = 10.0) -> None:
        self._stop(a)

    def stopJ(self, a: float = 2.0, asynchronous: bool = False) -> None:
        self._stop(a)
        if not asynchronous:
            while self._mode == "stop":
                self.step_period()

    def stopL(self, a: float = 10.0, asynchronous: bool = False) -> None:
        self.stopJ(a * 4.0, asynchronous)  # ~ rad/s^2 from the TCP deceleration (m/s^2) at ~0.25 m arm

    def triggerProtectiveStop(self) -> None:
        self._protective_stop("triggered by triggerProtectiveStop()")

    def getAsyncOperationProgress(self) -> int:
        """Like ur_rtde: < 0 when no asynchronous move runs, else the progress (0..)."""
        if self._mode != "move":
            return -1
        return int((self.time - self._move_t0) / self.dt)

    def isSteady(self) -> bool:
        return self._mode == "hold" and float(np.max(np.abs(self.getActualQd()))) < 1e-3

    def isConnected(self) -> bool:
        return self._connected

    def isProgramRunning(self) -> bool:
        return self._connected and self._stopped_at is None

    def disconnect(self) -> None:
        self._connected = False

    def reconnect(self) -> None:
        self._connected = True

    # ---------------------------------------------------------------- receive
    def _joint_states(self):
        return p.getJointStates(self._body, self._joints, physicsClientId=self._c)

    def getActualQ(self) -> list[float]:
        return [s[0] for s in self._joint_states()]

    def getActualQd(self) -> list[float]:
        return [s[1] for s in self._joint_states()]

    def getTargetQ(self) -> list[float]:
        return self._target_q.tolist()

    def getTargetQd(self) -> list[float]:
        return self._target_qd.tolist()

    def getJointTorques(self) -> list[float]:
        return [s[3] for s in self._joint_states()]

    def getActualTCPPose(self) -> list[float]:
        """TCP pose [x, y, z, rx, ry, rz] in the base frame (m, rad)."""
        st = p.getLinkState(self._body, self._tcp, computeForwardKinematics=True, physicsClientId=self._c)
        return [*st[4], *axis_angle_from_quaternion(*st[5]).tolist()]

    def getActualTCPSpeed(self) -> list[float]:
        """TCP twist [vx, vy, vz, wx, wy, wz] in the base frame (m/s, rad/s)."""
        st = p.getLinkState(self._body, self._tcp, computeLinkVelocity=True, computeForwardKinematics=True,
                            physicsClientId=self._c)
        return [*st[6], *st[7]]

    def getTimestamp(self) -> float:
        return self.time

    def isProtectiveStopped(self) -> bool:
        return self._stopped_at is not None

    def isEmergencyStopped(self) -> bool:
        return False

    def getRobotMode(self) -> int:
        return ROBOT_MODE_RUNNING

    def getSafetyMode(self) -> int:
        return SAFETY_MODE_PROTECTIVE_STOP if self._stopped_at is not None else SAFETY_MODE_NORMAL

    @property
    def protective_stop_reason(self) -> str:
        return self._stop_reason

    # ---------------------------------------------------------------- IO
    def setStandardDigitalOut(self, output_id: int, signal_level: bool) -> None:
        if not 0 <= output_id < 8:
            raise CommandRejected(f"standard digital output id {output_id} must be in 0..7")
        self._outputs["standard"][output_id] = bool(signal_level)

    def setToolDigitalOut(self, output_id: int, signal_level: bool) -> None:
        if not 0 <= output_id < 2:
            raise CommandRejected(f"tool digital output id {output_id} must be 0 or 1")
        self._outputs["tool"][output_id] = bool(signal_level)

    def getDigitalOutState(self, output_id: int) -> bool:
        if not 0 <= output_id < 8:
            raise CommandRejected(f"standard digital output id {output_id} must be in 0..7")
        return self._outputs["standard"][output_id]

    def getToolDigitalOutState(self, output_id: int) -> bool:
        return self._outputs["tool"][output_id]

    def set_digital_input(self, kind: str, input_id: int, level: bool) -> None:
        """The cell's wiring drives an input ("standard" 0..7 or "tool" 0..1), e.g. a gripper's grip-detected line."""
        n = len(self._inputs.get(kind, ()))
        if not 0 <= input_id < n:
            raise CommandRejected(f"{kind} digital input id {input_id} does not exist (kinds: standard 0..7, "
                                  f"tool 0..1)")
        self._inputs[kind][input_id] = bool(level)

    def getDigitalInState(self, input_id: int) -> bool:
        """ur_rtde numbering: 0..7 standard, 16..17 tool inputs."""
        if 0 <= input_id < 8:
            return self._inputs["standard"][input_id]
        if 16 <= input_id < 18:
            return self._inputs["tool"][input_id - 16]
        raise CommandRejected(f"digital input id {input_id} must be in 0..7 (standard) or 16..17 (tool)")

    def getActualDigitalInputBits(self) -> int:
        """Bits 0-7 standard inputs, 16-17 tool inputs (the RTDE ``actual_digital_input_bits`` layout)."""
        bits = sum(1 << i for i, v in enumerate(self._inputs["standard"]) if v)
        return bits | sum(1 << (16 + i) for i, v in enumerate(self._inputs["tool"]) if v)

    # ---------------------------------------------------------------- dashboard
    def unlockProtectiveStop(self) -> None:
        if self._stopped_at is None:
            return
        waited = self.time - self._stopped_at
        if waited < PROTECTIVE_STOP_UNLOCK_DELAY:
            raise CommandRejected(f"unlockProtectiveStop refused: {waited:.2f} s since the protective stop, "
                                  f"the controller needs {PROTECTIVE_STOP_UNLOCK_DELAY:.0f} s")
        self._stopped_at, self._stop_reason = None, ""
        self._target_q, self._target_qd, self._mode = np.array(self.getActualQ()), np.zeros(6), "hold"
        # as on a real UR, the arm may move away from the contact that stopped it: existing contacts are exempt
        # until they separate
        self._exempt = self._contacts()

    def closeSafetyPopup(self) -> None:
        return None

    def recover(self) -> None:
        """Wait out the controller's 5 s, then unlock (what a dashboard client does after a stop)."""
        if self._stopped_at is not None:
            self.wait(max(0.0, PROTECTIVE_STOP_UNLOCK_DELAY - (self.time - self._stopped_at)) + self.dt)
            self.unlockProtectiveStop()
            self.closeSafetyPopup()

    # ---------------------------------------------------------------- internals
    def _protective_stop(self, reason: str) -> None:
        if self._stopped_at is None:
            self._stopped_at, self._stop_reason = self.time, reason
            self._target_q, self._target_qd = np.array(self.getActualQ()), np.zeros(6)
            self._mode = "hold"

    def _next_target(self) -> tuple[np.ndarray, np.ndarray]:
        dt = self.dt
        q, qd = self._target_q, self._target_qd
        if self._stopped_at is not None or self._mode == "hold":
            return q.copy(), np.zeros(6)
        if self._mode == "servo":
            if self.time + 1e-12 < self._servo_until:
                remaining = self._servo_until - self.time
                step = min(dt, remaining) / remaining
                return q + (self._servo_q - q) * step, self._servo_qd.copy()
            # no new target: hold the last one (a stalled stream stops at its last target)
            return self._servo_q.copy(), np.zeros(6)
        if self._mode == "speed":
            qd_new = ramp_velocity(qd, self._speed_cmd, self._accel, dt)
            q_new = q + 0.5 * (qd + qd_new) * dt
            self._limit_or_stop(q_new, "speedJ")
            return q_new, qd_new
        if self._mode == "stop":
            qd_new = ramp_velocity(qd, np.zeros(6), self._accel, dt)
            if not np.any(qd_new):
                self._mode = "hold"
            return q + 0.5 * (qd + qd_new) * dt, qd_new
        # move
        t = self.time + dt - self._move_t0
        if self._move is not None:
            q_new, qd_new = self._move.at(t)
            if t >= self._move.t_total:
                self._mode = "hold"
            return q_new, qd_new
        start, goal, prof = self._linear
        s_vec, _ = prof.at(t)
        frac = float(s_vec[0] / prof.q1[0]) if prof.q1[0] > 0 else 1.0
        pose = self._interpolate_pose(start, goal, min(frac, 1.0))
        q_new = self._ik(pose, q)
        if t >= prof.t_total:
            self._mode = "hold"
        return q_new, (q_new - q) / dt

    def _limit_or_stop(self, q: np.ndarray, what: str) -> None:
        bad = (q < self._qmin) | (q > self._qmax)
        if np.any(bad):
            j = int(np.argmax(bad))
            self._protective_stop(f"{what}: joint {j} reached its position limit")

    @staticmethod
    def _interpolate_pose(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
        qa, qb = quaternion_from_axis_angle(a[3:]), quaternion_from_axis_angle(b[3:])
        qs = p.getQuaternionSlerp(qa, qb, s)
        return np.concatenate([a[:3] + (b[:3] - a[:3]) * s, axis_angle_from_quaternion(*qs)])

    def _ik(self, pose: np.ndarray, seed: np.ndarray) -> np.ndarray:
        """PyBullet's damped-least-squares IK for the TCP, seeded with ``seed`` (finger joints kept)."""
        n_dof = sum(1 for j in range(p.getNumJoints(self._body, physicsClientId=self._c))
                    if p.getJointInfo(self._body, j, physicsClientId=self._c)[2] != p.JOINT_FIXED)
        current = list(seed) + [0.0] * (n_dof - 6)
        # PyBullet's IK takes its target in the multibody's base frame (turned by pi about z), not the world's
        bp, bo = p.getBasePositionAndOrientation(self._body, physicsClientId=self._c)
        ip, io = p.invertTransform(bp, bo)
        pos, orn = p.multiplyTransforms(ip, io, pose[:3].tolist(), list(quaternion_from_axis_angle(pose[3:])))
        sol = p.calculateInverseKinematics(self._body, self._tcp, pos, orn, currentPositions=current,
                                           maxNumIterations=200, residualThreshold=1e-8,
                                           physicsClientId=self._c)
        return np.array(sol[:6])

    def _tcp_miss(self, q: np.ndarray, pose: np.ndarray) -> tuple[float, float]:
        """How far (m, rad) the TCP at joints ``q`` is from ``pose``: forward kinematics on the physics client with
        the world saved and restored around it (nothing moves; positions, velocities and contacts are put back)."""
        state = p.saveState(physicsClientId=self._c)
        try:
            for j, v in zip(self._joints, q, strict=True):
                p.resetJointState(self._body, j, float(v), physicsClientId=self._c)
            st = p.getLinkState(self._body, self._tcp, computeForwardKinematics=True, physicsClientId=self._c)
        finally:
            p.restoreState(state, physicsClientId=self._c)
            p.removeState(state, physicsClientId=self._c)
        miss = float(np.linalg.norm(np.array(st[4]) - pose[:3]))
        want = quaternion_from_axis_angle(pose[3:])
        turn = 2.0 * float(np.arccos(min(1.0, abs(float(np.dot(st[5], want))))))
        return miss, turn

    def _apply_targets(self, q: np.ndarray, qd: np.ndarray) -> None:
        p.setJointMotorControlArray(self._body, self._joints, p.POSITION_CONTROL, targetPositions=q.tolist(),
                                    targetVelocities=qd.tolist(), forces=self._tmax.tolist(),
                                    positionGains=[POSITION_GAIN] * 6, velocityGains=[VELOCITY_GAIN] * 6,
                                    physicsClientId=self._c)

    def _scene_contacts(self) -> list[tuple[int, list]]:
        """The arm's contact points with each static scene body now, as (scene body, points) in
        ``scene_bodies`` order: one ``getContactPoints(bodyA=arm)`` query, filtered here.

        PyBullet answers a query by walking the dispatcher's contact manifolds in order and keeping those that
        involve the filtered bodies, each point reported with the arm as body A; the points of one scene body
        filtered from the arm's query are thus exactly, and in the same order, those of a
        ``getContactPoints(bodyA=arm, bodyB=scene body)`` query (``tests/drivers/test_sim_speed.py`` compares
        the two period by period). One query instead of one per scene body (15 with the 12 boxes).
        """
        scene = self._scene_bodies()
        points: dict[int, list] = {b: [] for b in scene}
        for cp in p.getContactPoints(bodyA=self._body, physicsClientId=self._c):
            found = points.get(cp[2])
            if found is not None:
                found.append(cp)
        return [(b, points[b]) for b in scene]

    def _contacts(self) -> set[tuple[int, int]]:
        """(arm link, scene body) pairs in contact now."""
        return {(cp[3], other) for other, points in self._scene_contacts() for cp in points
                if cp[3] in self._arm_links}

    def _check_collisions(self) -> None:
        """Protective stop on a contact between the arm and the static scene above ``collision_force`` (N).

        Checked once per control period, after its last physics step (as the controller sees the arm once a
        period)."""
        if self._stopped_at is not None:
            return
        contacts = self._scene_contacts()
        if self._exempt:
            self._exempt &= {(cp[3], other) for other, points in contacts for cp in points
                             if cp[3] in self._arm_links}
        for other, points in contacts:
            for cp in points:
                if (cp[3], other) in self._exempt:
                    continue
                if cp[3] in self._arm_links and cp[9] > self._spec.collision_force:
                    name = p.getJointInfo(self._body, cp[3], physicsClientId=self._c)[12].decode()
                    self._protective_stop(f"collision of {name} with the scene (body {other}), "
                                          f"contact force {cp[9]:.0f} N > {self._spec.collision_force:.0f} N")
                    return
