"""The grasping primitive (Sec. III-B) and point-to-point transfers.

A top-down parallel-jaw grasp at a 3D point x with angle theta about gravity: from a rest state (or a moving one:
the loop turning to the grasp on its way home) the arm moves (jerk-limited, Ruckig) to a pre-grasp pose
``approach_height`` above x, descends along gravity in a straight Cartesian line until the TCP (fingertip
midpoint) meets x, holds while the fingers close,
then lifts ``lift_height`` straight up. The straight segments follow IK waypoints 5 mm apart, timed by
TOPP-RA under the joint limits and a TCP speed/acceleration cap.

theta (rad): the fingers close along (cos theta, sin theta, 0) in the base frame. The gripper is
symmetric, so theta and theta + pi grasp alike; the primitive uses whichever is nearer the start.

Events: ``approach_start``, ``gripper_close_command`` (TCP at x), ``lift_start``, ``lift_end``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import toppra

from planning.errors import InvalidInput, TrajectoryGenerationFailed, Unreachable
from planning.kinematics import ArmModel, ik
from planning.limits import JointLimits, check_start_motion
from planning.segments import ruckig_state_to_state, toppra_path
from planning.tool import RG2, GripperGeometry
from planning.trajectory import DEFAULT_DT, JointTrajectory, concatenate, hold

WAYPOINT_SPACING = 0.005  # m between IK waypoints on a straight Cartesian segment
MAX_WAYPOINT_JUMP = 0.2  # rad: a larger joint change between waypoints means a singularity on the line


@dataclass(frozen=True)
class GraspPlan:
    """A planned grasp: the trajectory and the key configurations (rad); ``theta`` is the angle used."""

    trajectory: JointTrajectory
    q_pregrasp: np.ndarray
    q_grasp: np.ndarray
    q_lifted: np.ndarray
    theta: float
    approach_speed: float = 0.0  # m/s: the TCP speed into the descent (lower than asked where the arm cannot stop)


def top_down_orientation(theta: float) -> np.ndarray:
    """TCP rotation (3x3): tool z straight down, fingers (tool y) along (cos theta, sin theta, 0)."""
    y = np.array([np.cos(theta), np.sin(theta), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.column_stack([np.cross(y, z), y, z])


def _pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def cartesian_line(arm: ArmModel, limits: JointLimits, q_start: np.ndarray, p_end: np.ndarray, dt: float,
                   max_speed: float, max_acceleration: float, start_speed: float = 0.0) -> JointTrajectory:
    """Straight TCP line from FK(q_start) to ``p_end`` (m) at constant orientation, ending at rest; it starts at
    rest, or entering the line at TCP speed ``start_speed`` (m/s, <= ``max_speed``).

    Timed by TOPP-RA under the joint limits and |TCP velocity| <= ``max_speed`` (m/s), |TCP acceleration
    along the line| <= ``max_acceleration`` (m/s^2). A moving start is sampled from t = 0 with the time stretched
    by less than one period so that the rest at ``p_end`` falls on a tick (speeds scale down by that factor).
    """
    from planning.kinematics import fk  # local: keeps this module's import list about grasping

    T0 = fk(arm, q_start)
    p0 = T0[:3, 3]
    length = float(np.linalg.norm(p_end - p0))
    if length < 1e-6:
        return hold(q_start, 0.0, dt)
    n = max(2, int(np.ceil(length / WAYPOINT_SPACING)) + 1)
    s = np.linspace(0.0, length, n)
    qs = [np.asarray(q_start, dtype=float)]
    for sk in s[1:]:
        q = ik(arm, _pose(T0[:3, :3], p0 + (p_end - p0) * sk / length), seed=qs[-1])
        jump = float(np.max(np.abs(q - qs[-1])))
        if jump > MAX_WAYPOINT_JUMP:
            raise Unreachable(f"the straight line to {np.round(p_end, 4).tolist()} passes a singularity: joints "
                              f"jump {jump:.3f} rad between waypoints {WAYPOINT_SPACING * 1000:.0f} mm apart")
        qs.append(q)
    waypoints = np.column_stack([np.array(qs), s])  # 7th dimension: arclength, to cap the TCP speed
    path = toppra.SplineInterpolator(s, waypoints)
    q, qd, qdd, _ = toppra_path(path, limits, dt, sd_end=0.0, extra_velocity=np.array([max_speed]),
                                extra_acceleration=np.array([max_acceleration]), sd_start=start_speed)
    q, qd, qdd = q[:, :6], qd[:, :6], qdd[:, :6]
    q[-1], qd[-1], qdd[-1] = qs[-1], 0.0, 0.0
    return JointTrajectory(dt, q, qd, qdd)


def plan_transfer(q_from, q_to, limits: JointLimits, dt: float = DEFAULT_DT) -> JointTrajectory:
    """Jerk-limited time-optimal rest-to-rest joint move (e.g. to the throw start)."""
    traj = ruckig_state_to_state(q_from, np.zeros(6), np.zeros(6), q_to, np.zeros(6), limits, dt)
    traj.validate(limits, check_jerk=True)
    return traj


def plan_grasp(arm: ArmModel, limits: JointLimits, q_start, position, theta: float,
               dt: float = DEFAULT_DT, approach_height: float = 0.15, lift_height: float = 0.10,
               close_time: float | None = None, max_tcp_speed: float = 0.5,
               max_tcp_acceleration: float = 3.0, ik_seed=None, start_qd=None, start_qdd=None,
               approach_speed: float = 0.0, either_way: bool = True) -> GraspPlan:
    """Plan the top-down grasp at ``position`` (base frame, m) with angle ``theta`` (rad) from ``q_start``: at rest,
    or moving with joint velocity ``start_qd`` (rad/s) and acceleration ``start_qdd`` (rad/s^2), the move to the
    pre-grasp pose then starting from that state (jerk-limited, Ruckig).

    ``ik_seed`` (rad, default ``q_start``) picks the IK branch of the pre-grasp pose: pass a fixed
    configuration to keep every grasp (and so every throw after it) on the same branch.

    ``either_way``: a parallel-jaw grasp at ``theta`` is the same grasp at ``theta + pi``, and the one whose
    pre-grasp joints are nearer the IK seed is executed (less wrist travel; which one depends on the position as
    well as the angle). False: ``theta`` exactly (the object then always lies the same way round in the fingers
    for the same picture, which a throw of an asymmetric object feels). ``GraspPlan.theta`` is the angle executed.

    ``approach_speed`` (m/s, <= ``max_tcp_speed``): the TCP speed, straight down, at which the move to the pre-grasp
    pose runs into the descent (0: it stops there first). Where the joints cannot stop the TCP within the descent
    from that speed (near the reach limit), half of it, then 0, is used (``GraspPlan.approach_speed``).

    ``close_time`` (s) defaults to the gripper's ``close_time``. Raises ``Unreachable`` when a pose on the
    primitive has no IK solution, ``InvalidInput`` for non-finite or out-of-range arguments.
    """
    x = np.asarray(position, dtype=float)
    q_start = np.asarray(q_start, dtype=float)
    if x.shape != (3,) or not np.all(np.isfinite(x)):
        raise InvalidInput(f"grasp position must be 3 finite numbers (m), got {np.asarray(position).tolist()}")
    qd0 = np.zeros(6) if start_qd is None else np.asarray(start_qd, dtype=float)
    qdd0 = np.zeros(6) if start_qdd is None else np.asarray(start_qdd, dtype=float)
    for name, a in (("q_start", q_start), ("start_qd", qd0), ("start_qdd", qdd0)):
        if a.shape != (6,) or not np.all(np.isfinite(a)):
            raise InvalidInput(f"{name} must be 6 finite numbers, got {a.tolist()}")
    check_start_motion(limits, qd0, qdd0)
    if isinstance(dt, bool) or not isinstance(dt, int | float | np.floating) or not (np.isfinite(dt) and 0 < dt <= 0.1):
        raise InvalidInput(f"dt must be a control period in (0, 0.1] s, got {dt!r}")
    for name, v in (("theta", theta), ("approach_height", approach_height), ("lift_height", lift_height),
                    ("max_tcp_speed", max_tcp_speed), ("max_tcp_acceleration", max_tcp_acceleration)):
        if not np.isfinite(v):
            raise InvalidInput(f"{name} must be finite, got {v!r}")
    for name, v in (("approach_height", approach_height), ("lift_height", lift_height),
                    ("max_tcp_speed", max_tcp_speed), ("max_tcp_acceleration", max_tcp_acceleration)):
        if v <= 0:
            raise InvalidInput(f"{name} must be > 0, got {v!r}")
    if not (np.isfinite(approach_speed) and 0 <= approach_speed <= max_tcp_speed):
        raise InvalidInput(f"approach_speed must be in [0, max_tcp_speed = {max_tcp_speed}] m/s, "
                           f"got {approach_speed!r}")
    close_time = arm.gripper.close_time if close_time is None else float(close_time)
    if not (np.isfinite(close_time) and close_time >= 0):
        raise InvalidInput(f"close_time must be finite and >= 0 s, got {close_time!r}")

    pre = x + np.array([0.0, 0.0, approach_height])
    seed = q_start if ik_seed is None else np.asarray(ik_seed, dtype=float)
    best = None
    errors = []
    for th in ((theta, theta + np.pi) if either_way else (theta,)):
        try:
            q_pre = ik(arm, _pose(top_down_orientation(th), pre), seed=seed)
        except Unreachable as e:
            errors.append(str(e))
            continue
        if best is None or np.linalg.norm(q_pre - seed) < np.linalg.norm(best[1] - seed):
            best = (th, q_pre)
    if best is None:
        raise Unreachable(f"pre-grasp pose above {np.round(x, 4).tolist()} is unreachable: {errors[0]}")
    th, q_pre = best

    # near the reach limit the joints may not stop the TCP within the descent from approach_speed: enter it
    # slower, at worst from rest (TOPP-RA says the moving start is not controllable)
    for v in ((approach_speed, approach_speed / 2, 0.0) if approach_speed > 0 else (0.0,)):
        try:
            approach = cartesian_line(arm, limits, q_pre, x, dt, max_tcp_speed, max_tcp_acceleration, v)
            break
        except TrajectoryGenerationFailed:
            if v == 0.0:
                raise
    approach_speed = v
    if np.any(qd0 != 0) or np.any(qdd0 != 0) or approach_speed > 0:
        transfer = ruckig_state_to_state(q_start, qd0, qdd0, q_pre, approach.qd[0], limits, dt)
        transfer.validate(limits, check_jerk=True)
    else:
        transfer = plan_transfer(q_start, q_pre, limits, dt)
    q_grasp = approach.q[-1].copy()
    closing = hold(q_grasp, close_time, dt, event="gripper_close_command")
    lift = cartesian_line(arm, limits, q_grasp, x + np.array([0.0, 0.0, lift_height]), dt,
                          max_tcp_speed, max_tcp_acceleration)
    approach.events["approach_start"] = 0
    lift.events["lift_start"] = 0
    traj = concatenate(concatenate(concatenate(transfer, approach), closing), lift)
    traj.events["lift_end"] = len(traj.q) - 1
    traj.validate(limits)
    return GraspPlan(traj, q_pre, q_grasp, traj.q[-1].copy(), float(th), float(approach_speed))


def fingers_inside_walls(x: np.ndarray, y: np.ndarray, z: np.ndarray, thetas: np.ndarray,
                         x_bounds: tuple[float, float], y_bounds: tuple[float, float], wall_top: float,
                         gripper: GripperGeometry = RG2, margin: float = 0.01) -> np.ndarray:
    """Which top-down grasps keep the open fingers clear of a rectangular bin's walls.

    ``x``, ``y``, ``z`` (any common shape S, base frame, m) are grasp points (the TCP at the fingertips);
    ``thetas`` (R,) grasp angles (rad, the closing axis as in ``plan_grasp``). The walls stand on the
    inside edges ``x_bounds`` x ``y_bounds`` up to ``wall_top`` (m). A grasp whose fingertips end above
    ``wall_top`` is always clear; below it, the footprint of both open finger pads (plus ``margin``, m)
    must lie inside the bounds. Returns a bool array of shape (R, *S).
    """
    x, y, z = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(z, float))
    th = np.asarray(thetas, float).reshape((-1,) + (1,) * x.ndim)
    a = gripper.max_opening / 2 + gripper.finger_thickness  # half-extent along the closing axis
    b = gripper.finger_depth / 2  # half-extent across it
    c, s = np.abs(np.cos(th)), np.abs(np.sin(th))
    ex, ey = a * c + b * s + margin, a * s + b * c + margin
    inside = ((x - ex >= x_bounds[0]) & (x + ex <= x_bounds[1]) & (y - ey >= y_bounds[0]) & (y + ey <= y_bounds[1]))
    return inside | (z >= wall_top + margin)


def top_down_reach(arm: ArmModel, z: float, seed=None, r_lo: float = 0.2, r_hi: float = 1.2,
                   tol: float = 1e-3) -> float:
    """Largest horizontal distance (m) from the base axis at which a top-down TCP pose at height ``z`` (m,
    base frame) has an IK solution inside the joint limits.

    Top-down reach is symmetric about the base axis (joint 1 turns the whole arm), so one bisection along a
    ray serves every azimuth. ``r_lo`` must be reachable. Raises ``Unreachable`` if it is not.
    """
    R = top_down_orientation(0.0)

    def reachable(r: float) -> bool:
        try:
            ik(arm, _pose(R, np.array([0.0, -r, z])), seed)
            return True
        except Unreachable:
            return False

    if not reachable(r_lo):
        raise Unreachable(f"top-down pose at {r_lo} m from the base axis, z = {z} m is unreachable")
    while r_hi - r_lo > tol:
        mid = 0.5 * (r_lo + r_hi)
        r_lo, r_hi = (mid, r_hi) if reachable(mid) else (r_lo, mid)
    return r_lo
