"""The throwing primitive (Sec. IV-C): curl, uncurl, release on a control tick, brake.

From the post-grasp state the arm moves time-optimally to the release state (q_r, qd_r, qdd_r = 0)
that puts the TCP at the ballistic release position with the commanded release velocity, the
fingers' axis orthogonal to the throw plane; the release falls exactly on a control tick. It then
brakes to rest within the limits. When the start is close to the release configuration the
time-optimal motion winds up by itself (the curl) before uncurling at speed.

Backends (one API, ``backend=``):
- ``"ruckig"``: jerk-limited state-to-state (any start state), then a jerk-limited stop.
- ``"toppra"``: path-constrained (start at rest): a joint-space cubic that leaves the start backwards
  (the curl) and arrives along qd_r, parametrised time-optimally by TOPP-RA, a constant-velocity
  ``cruise`` of a few ticks into the release (so qdd_r = 0 exactly), then the time-optimal stop along
  the straight joint-space line of qd_r (constant deceleration, no jerk limit).

Events on the returned trajectory: ``release`` (the release tick), ``gripper_open_command``
(``release_latency`` seconds earlier, rounded to a tick) and ``stop`` (at rest).

Inputs are split like Ruckig's ``InputParameter``: a ``ThrowInput`` holds what stays fixed for a cell (the
release constants, control period, gravity, gripper latency, joint limits, backend, TCP floor) and is
validated once when it is built; ``plan_throw(arm, inp, target, start_q, ...)`` takes what changes per throw
(the target, the post-grasp state and an optional commanded release speed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import toppra

from planning.ballistics import GRAVITY, BallisticRelease, plan_release
from planning.errors import InfeasibleThrow, InvalidInput, TrajectoryGenerationFailed
from planning.kinematics import ArmModel, fk
from planning.limits import JointLimits, check_start_motion
from planning.release import (
    DEFAULT_VELOCITY_MARGIN,
    ReleaseConfiguration,
    optimal_release,
    release_joint_state,
)
from planning.segments import ruckig_brake, ruckig_state_to_state, toppra_path
from planning.trajectory import DEFAULT_DT, JointTrajectory, concatenate

BACKENDS = ("ruckig", "toppra")
TOPPRA_CRUISE_TICKS = 4  # constant-velocity ticks into the release on the TOPP-RA backend
TOPPRA_CURL_SCALES = (0.5, 1.0, 2.0, 4.0)  # start-tangent lengths tried, shortest throw wins


@dataclass(frozen=True)
class ThrowPlan:
    """A planned throw.

    Attributes:
        trajectory: samples at ``dt`` with events ``release``, ``gripper_open_command``, ``stop``.
        release: the commanded ballistic release state (TCP, base frame).
        q_release, qd_release: the joint state at the release tick (rad, rad/s).
        max_speed: largest release speed of this release configuration (m/s).
        speed_margin: max_speed / release speed - 1.
        backend: "ruckig" or "toppra".
    """

    trajectory: JointTrajectory
    release: BallisticRelease
    q_release: np.ndarray
    qd_release: np.ndarray
    max_speed: float
    speed_margin: float
    backend: str


@dataclass(frozen=True, eq=False)
class ThrowInput:
    """The per-cell inputs of ``plan_throw``, validated on construction (compared by identity).

    Units: m, s, rad; heights in the robot base frame (z up). Build one per cell (``tossingbot.cell.arm.
    throw_input``) or per experiment and pass it to every ``plan_throw`` call; ``dataclasses.replace`` makes
    a variant (another backend, another latency) and validates it again.

    Attributes:
        limits: joint limits the trajectory must respect (position, velocity, acceleration, jerk).
        c_d: release circle radius: horizontal distance of the release position from the base z axis (m, > 0).
        c_h: release height: base-frame z of the release position (m).
        dt: control period (s), in (0, 0.1]; the release falls exactly on a tick.
        gravity: magnitude of gravitational acceleration along base -z (m/s^2, > 0).
        release_latency: gripper opening latency (s, >= 0): ``gripper_open_command`` comes that much before
            the release tick (rounded to a tick).
        velocity_margin: fraction of each joint's velocity limit kept in reserve at release, in [0, 1); used
            to compute the release configuration when ``release_cfg`` is None.
        release_cfg: a precomputed release configuration (``planning.release.optimal_release``) for these
            c_d, c_h and velocity_margin; None computes (and caches) it on the first plan.
        min_tcp_height: if given (m, base z), every 5th sample's TCP must stay above it (e.g. the table plus a
            clearance), else ``InfeasibleThrow``; costs about 0.2 ms per plan. None: no check.
        backend: "ruckig" (any start state) or "toppra" (start at rest).

    Raises:
        InvalidInput: a value is NaN/inf or outside its domain (the message names the value and the limit).
    """

    limits: JointLimits
    c_d: float
    c_h: float
    dt: float = DEFAULT_DT
    gravity: float = GRAVITY
    release_latency: float = 0.0
    velocity_margin: float = DEFAULT_VELOCITY_MARGIN
    release_cfg: ReleaseConfiguration | None = None
    min_tcp_height: float | None = None
    backend: str = "ruckig"

    def __post_init__(self) -> None:
        if not isinstance(self.limits, JointLimits):
            raise InvalidInput(f"ThrowInput.limits must be a JointLimits, got {type(self.limits).__name__}")
        for name in ("c_d", "c_h", "dt", "gravity", "release_latency", "velocity_margin"):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))
        if self.min_tcp_height is not None:
            object.__setattr__(self, "min_tcp_height", _finite("min_tcp_height", self.min_tcp_height))
        if self.c_d <= 0:
            raise InvalidInput(f"ThrowInput.c_d = {self.c_d!r} m must be > 0 m")
        if not 0 < self.dt <= 0.1:
            raise InvalidInput(f"ThrowInput.dt = {self.dt!r} s must be in (0, 0.1] s")
        if self.gravity <= 0:
            raise InvalidInput(f"ThrowInput.gravity = {self.gravity!r} m/s^2 must be > 0 m/s^2")
        if self.release_latency < 0:
            raise InvalidInput(f"ThrowInput.release_latency = {self.release_latency!r} s must be >= 0 s")
        if not 0 <= self.velocity_margin < 1:
            raise InvalidInput(f"ThrowInput.velocity_margin = {self.velocity_margin!r} must be in [0, 1)")
        if self.backend not in BACKENDS:
            raise InvalidInput(f"unknown throw backend {self.backend!r}; choose one of {BACKENDS}")
        cfg = self.release_cfg
        if cfg is not None:
            if not isinstance(cfg, ReleaseConfiguration):
                raise InvalidInput(f"ThrowInput.release_cfg must be a ReleaseConfiguration or None, "
                                   f"got {type(cfg).__name__}")
            for name, mine, theirs in (("c_d", self.c_d, cfg.c_d), ("c_h", self.c_h, cfg.c_h),
                                       ("velocity_margin", self.velocity_margin, cfg.velocity_margin)):
                if not math.isclose(mine, theirs, rel_tol=1e-12, abs_tol=1e-12):
                    raise InvalidInput(f"ThrowInput.release_cfg was computed for {name} = {theirs!r}, "
                                       f"not this input's {name} = {mine!r}")

    def release_configuration(self, arm: ArmModel) -> ReleaseConfiguration:
        """``release_cfg``, or the optimal one for (c_d, c_h, velocity_margin) on ``arm`` (cached)."""
        if self.release_cfg is not None:
            return self.release_cfg
        return optimal_release(arm, self.c_d, self.c_h, self.limits, self.velocity_margin)


def _finite(name: str, v) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise InvalidInput(f"ThrowInput.{name} must be a number, got {v!r}") from None
    if not math.isfinite(f):
        raise InvalidInput(f"ThrowInput.{name} must be finite, got {v!r}")
    return f


def throw_release_state(arm: ArmModel, inp: ThrowInput, target, q_seed: np.ndarray, speed: float | None = None
                        ) -> tuple[BallisticRelease, np.ndarray, np.ndarray, ReleaseConfiguration]:
    """The ballistic release for ``target`` (m, base frame) and the joint state that realises it.

    ``speed`` overrides the ballistic |v| (m/s) while keeping the release position and direction (used by
    the learned residual and by exploration); ``q_seed`` (rad) picks joint 1's turn. Returns (release, q_r
    (rad), qd_r (rad/s), release configuration).
    """
    cfg = inp.release_configuration(arm)
    rel = plan_release(target, inp.c_d, inp.c_h, inp.gravity)
    if speed is not None:
        if isinstance(speed, bool) or not isinstance(speed, int | float | np.floating | np.integer):
            raise InvalidInput(f"release speed must be a number of m/s (or None: the ballistic speed), got {speed!r}")
        if not (np.isfinite(speed) and speed > 0):
            raise InvalidInput(f"release speed must be finite and > 0 m/s, got {speed!r}")
        scale = float(speed) / rel.speed
        rel = BallisticRelease(rel.position, rel.velocity * scale, float(speed), rel.horizontal_speed * scale,
                               rel.azimuth, float("nan"))
    limits = inp.limits
    q_r, qd_r = release_joint_state(cfg, rel.azimuth, rel.speed, float(q_seed[0]),
                                    float(limits.position_min[0]), float(limits.position_max[0]))
    return rel, q_r, qd_r, cfg


def throw_start(q_release: np.ndarray, qd_release: np.ndarray, limits: JointLimits,
                run_up: float = 1.25) -> np.ndarray:
    """A rest configuration behind the release on the straight joint line of qd_r: the curled pose.

    From it a straight-line acceleration at the largest rate the joint limits allow reaches qd_r at q_r
    with ``run_up`` times the minimum distance.
    """
    speed = float(np.linalg.norm(qd_release))
    if speed == 0:
        return np.asarray(q_release, dtype=float).copy()
    u = qd_release / speed
    a = float(np.min(limits.acceleration / np.maximum(np.abs(u), 1e-12)))
    return q_release - u * run_up * speed ** 2 / (2 * a)


def plan_throw(arm: ArmModel, inp: ThrowInput, target, start_q, start_qd=None, start_qdd=None,
               speed: float | None = None) -> ThrowPlan:
    """Plan a throw that lands the grasped object (a point mass at the TCP) on ``target``.

    Args:
        arm: the arm model (``planning.kinematics.load_ur5``); its TCP is the thrown point.
        inp: the per-cell inputs (release constants, dt, gravity, latency, limits, backend, TCP floor).
        target: landing point (x, y, z) in the robot base frame (m).
        start_q, start_qd, start_qdd: the post-grasp joint state (rad, rad/s, rad/s^2); velocity and
            acceleration default to 0 (the "toppra" backend needs them 0).
        speed: release speed |v| (m/s) instead of the ballistic one (residual physics, exploration); the
            release position and direction stay the ballistic ones.

    Raises:
        InvalidInput, InfeasibleThrow, ReleaseSpeedTooHigh, Unreachable, TrajectoryGenerationFailed,
        LimitViolation (all ``PlanningError``); nothing is partially planned.
    """
    if not isinstance(inp, ThrowInput):
        raise InvalidInput(f"plan_throw needs a ThrowInput as its second argument, got {type(inp).__name__}")
    limits, dt, backend = inp.limits, inp.dt, inp.backend
    q0 = np.asarray(start_q, dtype=float)
    qd0 = np.zeros(6) if start_qd is None else np.asarray(start_qd, dtype=float)
    qdd0 = np.zeros(6) if start_qdd is None else np.asarray(start_qdd, dtype=float)
    for name, a in (("start_q", q0), ("start_qd", qd0), ("start_qdd", qdd0)):
        if a.shape != (6,) or not np.all(np.isfinite(a)):
            raise InvalidInput(f"{name} must be 6 finite numbers, got {np.asarray(a).tolist()}")
    bad = (q0 < limits.position_min) | (q0 > limits.position_max)
    if np.any(bad):
        j = int(np.argmax(bad))
        raise InvalidInput(f"start_q[{j}] = {q0[j]:.4f} rad is outside [{limits.position_min[j]:.4f}, "
                           f"{limits.position_max[j]:.4f}]")
    check_start_motion(limits, qd0, qdd0)
    rel, q_r, qd_r, cfg = throw_release_state(arm, inp, target, q0, speed)

    if backend == "ruckig":
        to_release = ruckig_state_to_state(q0, qd0, qdd0, q_r, qd_r, limits, dt)
        brake = ruckig_brake(q_r, qd_r, np.zeros(6), limits, dt)
    else:
        if np.any(qd0 != 0) or np.any(qdd0 != 0):
            raise InvalidInput("the toppra throw backend plans from rest; use backend='ruckig' for a moving start")
        to_release = _toppra_to_release(q0, q_r, qd_r, limits, dt)
        brake = _line_brake(q_r, qd_r, limits, dt)
    traj = concatenate(to_release, brake)
    k_rel = len(to_release.q) - 1
    k_open = k_rel - int(round(inp.release_latency / dt))
    if k_open < 0:
        raise InvalidInput(f"release_latency {inp.release_latency} s is longer than the motion before release "
                           f"({k_rel * dt:.3f} s)")
    traj.events.update({"gripper_open_command": k_open, "release": k_rel, "stop": len(traj.q) - 1})
    traj.validate(limits, check_jerk=(backend == "ruckig"))
    min_tcp_height = inp.min_tcp_height
    if min_tcp_height is not None:
        z = np.array([fk(arm, q)[2, 3] for q in traj.q[::5]])
        if z.min() < min_tcp_height:
            k = int(np.argmin(z)) * 5
            raise InfeasibleThrow(f"the throw takes the TCP down to z = {z.min():.3f} m at t = {k * dt:.3f} s, "
                                  f"below the allowed {min_tcp_height:.3f} m")
    return ThrowPlan(traj, rel, q_r, qd_r, cfg.max_speed, cfg.max_speed / rel.speed - 1.0, backend)


def _toppra_to_release(q0: np.ndarray, q_r: np.ndarray, qd_r: np.ndarray, limits: JointLimits,
                       dt: float) -> JointTrajectory:
    cruise = TOPPRA_CRUISE_TICKS * dt
    q_c = q_r - qd_r * cruise
    length = max(float(np.linalg.norm(q_c - q0)), 1e-3)
    u = qd_r / max(float(np.linalg.norm(qd_r)), 1e-12)
    best = None
    failures = []
    for curl in TOPPRA_CURL_SCALES:
        path = toppra.SplineInterpolator([0.0, 1.0], np.stack([q0, q_c]),
                                         bc_type=((1, -curl * length * u), (1, length * u)))
        sd_end = float(np.linalg.norm(qd_r)) / length
        try:
            q, qd, qdd, T = toppra_path(path, limits, dt, sd_end=sd_end)
        except TrajectoryGenerationFailed as e:
            failures.append(f"curl {curl}: {e}")
            continue
        if best is None or T < best[3]:
            best = (q, qd, qdd, T)
    if best is None:
        raise TrajectoryGenerationFailed("TOPP-RA could not reach the release state: " + "; ".join(failures))
    q, qd, qdd, _ = best
    q[-1], qd[-1] = q_c, qd_r  # exact path end
    ks = np.arange(1, TOPPRA_CRUISE_TICKS + 1)[:, None]
    q = np.vstack([q, q_c + qd_r * ks * dt])
    qd = np.vstack([qd, np.tile(qd_r, (TOPPRA_CRUISE_TICKS, 1))])
    qdd = np.vstack([qdd[:-1], np.zeros((TOPPRA_CRUISE_TICKS + 1, 6))])
    q[-1] = q_r
    return JointTrajectory(dt, q, qd, qdd)


def _line_brake(q_r: np.ndarray, qd_r: np.ndarray, limits: JointLimits, dt: float) -> JointTrajectory:
    """Time-optimal stop along the straight joint line of qd_r (what TOPP-RA gives on a line, exactly)."""
    v = float(np.linalg.norm(qd_r))
    u = qd_r / v
    b = float(np.min(limits.acceleration / np.maximum(np.abs(u), 1e-12)))  # path deceleration (rad/s^2)
    t_stop = v / b
    n = int(np.ceil(t_stop / dt - 1e-9))
    t = np.minimum(np.arange(n + 1) * dt, t_stop)[:, None]
    s = v * t - 0.5 * b * t ** 2
    sd = np.maximum(v - b * t, 0.0)
    sd[-1] = 0.0  # at rest exactly
    sdd = np.where(np.arange(n + 1)[:, None] * dt < t_stop, -b, 0.0)
    sdd[0] = 0.0  # the release tick itself is still in the cruise
    return JointTrajectory(dt, q_r + u * s, u * sd, u * sdd)
