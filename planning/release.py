"""The joint-space release state of a throw: the configuration and joint velocities at release.

Given the release circle (c_d, c_h) and the 45-degree release direction, the arm must reach the
release position with the fingers' axis (tool0 y) orthogonal to the vertical throw plane, and move
its TCP along the release direction. The TCP's pitch about the finger axis, the IK branch and the
joint velocities are free. ``optimal_release`` picks them to maximise the release speed the arm can
reach within its velocity limits (a linear programme per pitch and branch):

    maximise s  subject to  J_v(q) qd = s v_hat,  J_w(q) qd = w n,  |qd_i| <= (1 - margin) qd_max_i

where n is the finger axis: the gripper may only pitch about that axis at release, so the axis stays
orthogonal to the throw plane. The UR5 is symmetric about joint 1, so the optimum for the throw
direction along +x serves every azimuth: rotate joint 1 by the azimuth (``release_joint_state``).

Units: m, rad, s. Frame: robot base frame.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from planning.errors import InvalidInput, ReleaseSpeedTooHigh, Unreachable
from planning.kinematics import ArmModel, ik_all, jacobian
from planning.limits import JointLimits

RELEASE_DIRECTION_X = np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)  # 45 degrees up along +x
FINGER_AXIS_X = np.array([0.0, 1.0, 0.0])  # orthogonal to the x-z throw plane
DEFAULT_VELOCITY_MARGIN = 0.05  # fraction of each joint's velocity limit kept in reserve at release


@dataclass(frozen=True)
class ReleaseConfiguration:
    """The release state for a throw along +x (azimuth 0); rotate joint 1 for other azimuths.

    Attributes:
        q: joint angles at release (rad).
        qd_per_speed: joint velocities per 1 m/s of TCP release speed (rad/s per m/s).
        max_speed: largest release speed (m/s) with every |qd_i| <= (1 - velocity_margin) qd_max_i.
        pitch: angle (rad) of the tool z axis from straight down, towards +x, at release.
        c_d, c_h: release circle radius and height (m).
        velocity_margin: fraction of each joint's velocity limit kept in reserve.
    """

    q: np.ndarray
    qd_per_speed: np.ndarray
    max_speed: float
    pitch: float
    c_d: float
    c_h: float
    velocity_margin: float


def release_orientation(pitch: float) -> np.ndarray:
    """Rotation (3x3) of the TCP for a throw along +x: finger axis (tool y) along +y, tool z pitched
    by ``pitch`` rad from straight down (-z) towards +x."""
    y = FINGER_AXIS_X
    z = np.array([np.sin(pitch), 0.0, -np.cos(pitch)])
    return np.column_stack([np.cross(y, z), y, z])


def max_release_speed(arm: ArmModel, q: np.ndarray, direction: np.ndarray, finger_axis: np.ndarray,
                      velocity_limit: np.ndarray) -> tuple[float, np.ndarray]:
    """Largest TCP speed along ``direction`` at ``q`` with |qd| <= ``velocity_limit`` and angular velocity
    only about ``finger_axis``. Returns (speed in m/s, joint velocities in rad/s at that speed)."""
    J = jacobian(arm, q)
    # variables x = [qd (6), s, w]
    A_eq = np.zeros((6, 8))
    A_eq[:3, :6] = J[:3]
    A_eq[:3, 6] = -direction
    A_eq[3:, :6] = J[3:]
    A_eq[3:, 7] = -finger_axis
    c = np.zeros(8)
    c[6] = -1.0
    bounds = [(-v, v) for v in velocity_limit] + [(0, None), (None, None)]
    res = linprog(c, A_eq=A_eq, b_eq=np.zeros(6), bounds=bounds, method="highs")
    if res.status != 0:
        return 0.0, np.zeros(6)
    return float(res.x[6]), np.asarray(res.x[:6])


@functools.lru_cache(maxsize=32)
def _optimal_release_cached(arm: ArmModel, c_d: float, c_h: float, limits: JointLimits,
                            velocity_margin: float, pitch_step: float) -> ReleaseConfiguration:
    r = np.array([c_d, 0.0, c_h])
    vlim = limits.velocity * (1.0 - velocity_margin)
    best: ReleaseConfiguration | None = None
    for pitch in np.arange(-np.pi, np.pi, pitch_step):
        T = np.eye(4)
        T[:3, :3] = release_orientation(pitch)
        T[:3, 3] = r
        # seed zeros: the branch set is the same; the wrap keeps joints near the middle of their range
        for q in ik_all(arm, T):
            s, qd = max_release_speed(arm, q, RELEASE_DIRECTION_X, FINGER_AXIS_X, vlim)
            if s > 0 and (best is None or s > best.max_speed + 1e-9):
                best = ReleaseConfiguration(q=q, qd_per_speed=qd / s, max_speed=s, pitch=float(pitch),
                                            c_d=c_d, c_h=c_h, velocity_margin=velocity_margin)
    if best is None:
        raise Unreachable(f"no release configuration reaches the release circle c_d = {c_d} m at c_h = {c_h} m "
                          f"with the finger axis orthogonal to the throw plane")
    return best


def optimal_release(arm: ArmModel, c_d: float, c_h: float, limits: JointLimits,
                    velocity_margin: float = DEFAULT_VELOCITY_MARGIN,
                    pitch_step: float = np.deg2rad(5.0)) -> ReleaseConfiguration:
    """The release configuration of greatest speed margin (cached per arguments; ~0.5 s the first time)."""
    for name, v in (("c_d", c_d), ("c_h", c_h), ("velocity_margin", velocity_margin), ("pitch_step", pitch_step)):
        if not np.isfinite(v):
            raise InvalidInput(f"{name} must be finite, got {v!r}")
    if not 0 <= velocity_margin < 1:
        raise InvalidInput(f"velocity_margin must be in [0, 1), got {velocity_margin}")
    return _optimal_release_cached(arm, float(c_d), float(c_h), limits, float(velocity_margin), float(pitch_step))


def release_joint_state(cfg: ReleaseConfiguration, azimuth: float, speed: float, q1_seed: float,
                        q1_min: float, q1_max: float) -> tuple[np.ndarray, np.ndarray]:
    """(q_r, qd_r) for a release at ``azimuth`` (rad) with TCP speed ``speed`` (m/s).

    Joint 1 is ``cfg.q[0] + azimuth`` shifted by a multiple of 2 pi to the value nearest ``q1_seed`` inside
    [q1_min, q1_max]. Raises ``ReleaseSpeedTooHigh`` above ``cfg.max_speed``.
    """
    if not (np.isfinite(speed) and speed >= 0):
        raise InvalidInput(f"release speed must be finite and >= 0 m/s, got {speed!r}")
    if speed > cfg.max_speed:
        raise ReleaseSpeedTooHigh(speed, cfg.max_speed,
                                  f"c_d = {cfg.c_d} m, c_h = {cfg.c_h} m, velocity margin "
                                  f"{cfg.velocity_margin:.0%}")
    q = cfg.q.copy()
    base = q[0] + azimuth
    k = np.round((q1_seed - base) / (2 * np.pi))
    options = [base + 2 * np.pi * (k + d) for d in (-1, 0, 1)]
    options = [o for o in options if q1_min <= o <= q1_max]
    if not options:
        raise Unreachable(f"joint 1 cannot reach the release azimuth {azimuth:.4f} rad inside its limits")
    q[0] = min(options, key=lambda o: abs(o - q1_seed))
    return q, cfg.qd_per_speed * speed
