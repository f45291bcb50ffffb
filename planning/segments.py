"""Time-optimal trajectory segments from the two backends, sampled on the control grid.

- Ruckig (community edition): jerk-limited, state-to-state. Durations are rounded up to whole control
  periods (``DurationDiscretization.Discrete``), so a segment's end state lands exactly on a tick.
  The community edition ignores position limits; ``JointTrajectory.validate`` checks them afterwards.
- TOPP-RA: time-optimal parametrisation of a given geometric path under velocity and acceleration
  limits (``ParametrizeConstAccel``, which respects the acceleration limits; no jerk limits).

Units: rad, rad/s, rad/s^2, s.
"""

from __future__ import annotations

import logging

import numpy as np
import ruckig
import toppra
import toppra.algorithm
import toppra.constraint

from planning.errors import InvalidInput, TrajectoryGenerationFailed
from planning.limits import JointLimits
from planning.trajectory import JointTrajectory

logging.getLogger("toppra").setLevel(logging.ERROR)  # failures are raised as TrajectoryGenerationFailed

# Ruckig may overshoot a target velocity that sits right at the limit; plan 1 % inside it.
RUCKIG_VELOCITY_SCALE = 0.99
# TOPP-RA's QP solutions sit on the acceleration limit up to ~1e-4 relative: plan 0.5 % inside it.
TOPPRA_ACCELERATION_SCALE = 0.995


def _finite(name: str, a) -> np.ndarray:
    a = np.asarray(a, dtype=float).reshape(-1)
    if a.shape != (6,) or not np.all(np.isfinite(a)):
        raise InvalidInput(f"{name} must be 6 finite numbers, got {np.asarray(a).tolist()}")
    return a


def _sample_ruckig(traj: ruckig.Trajectory, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample at t_k = k dt, k = 0..duration/dt: vectorised over Ruckig's 7-phase jerk profiles."""
    n = int(round(traj.duration / dt))
    t = np.arange(n + 1) * dt
    profs = traj.profiles[0]
    if any(p.brake.duration > 0 or p.accel.duration > 0 for p in profs):  # rare pre-phases: let Ruckig evaluate
        return _sample_ruckig_loop(traj, t)
    durations = np.array([p.t for p in profs])  # 6 x 7 phase durations
    j = np.array([p.j for p in profs])  # 6 x 7
    a, v, x = (np.array([getattr(p, f) for p in profs])[:, :7] for f in ("a", "v", "p"))  # phase starts
    ends = np.cumsum(durations, axis=1)
    # flat index of each sample's phase: phase boundaries of all joints, offset so one searchsorted serves all
    span = float(t[-1]) + 1.0
    flat_ends = (ends + span * np.arange(6)[:, None]).ravel()
    idx = np.searchsorted(flat_ends, (t[:, None] + span * np.arange(6)[None, :]).ravel(), side="right")
    idx = np.minimum(idx.reshape(-1, 6) - 7 * np.arange(6)[None, :], 6) + 7 * np.arange(6)[None, :]
    tau = t[:, None] - (ends.ravel()[idx] - durations.ravel()[idx])
    jj, aa, vv, xx = j.ravel()[idx], a.ravel()[idx], v.ravel()[idx], x.ravel()[idx]
    qdd = aa + jj * tau
    qd = vv + tau * (aa + 0.5 * jj * tau)
    q = xx + tau * (vv + tau * (0.5 * aa + jj * tau / 6.0))
    return q, qd, qdd


def _sample_ruckig_loop(traj: ruckig.Trajectory, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    out = np.array([traj.at_time(tk) for tk in t])  # (n, 3, 6)
    return out[:, 0].copy(), out[:, 1].copy(), out[:, 2].copy()


def _ruckig_input(q0, qd0, qdd0, limits: JointLimits) -> ruckig.InputParameter:
    inp = ruckig.InputParameter(6)
    inp.current_position = q0
    inp.current_velocity = qd0
    inp.current_acceleration = qdd0
    inp.max_velocity = limits.velocity * RUCKIG_VELOCITY_SCALE
    inp.max_acceleration = limits.acceleration
    inp.max_jerk = limits.jerk
    inp.duration_discretization = ruckig.DurationDiscretization.Discrete
    return inp


def _ruckig_solve(inp: ruckig.InputParameter, dt: float, what: str) -> ruckig.Trajectory:
    otg = ruckig.Ruckig(6, dt)
    traj = ruckig.Trajectory(6)
    try:
        result = otg.calculate(inp, traj)
    except ruckig.RuckigError as e:  # raised for invalid input
        raise TrajectoryGenerationFailed(f"Ruckig rejected the {what}: {e}") from e
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise TrajectoryGenerationFailed(f"Ruckig failed on the {what}: {result}")
    return traj


def ruckig_state_to_state(q0, qd0, qdd0, q1, qd1, limits: JointLimits, dt: float) -> JointTrajectory:
    """Jerk-limited time-optimal move from (q0, qd0, qdd0) to (q1, qd1, qdd = 0); ends on a tick."""
    q0, qd0, qdd0, q1, qd1 = (_finite(n, a) for n, a in
                              (("q0", q0), ("qd0", qd0), ("qdd0", qdd0), ("q1", q1), ("qd1", qd1)))
    over = np.abs(qd1) > limits.velocity * RUCKIG_VELOCITY_SCALE
    if np.any(over):
        j = int(np.argmax(over))
        raise InvalidInput(f"target velocity {qd1[j]:.4f} rad/s of joint {j} exceeds "
                           f"{RUCKIG_VELOCITY_SCALE:.0%} of its limit {limits.velocity[j]:.4f} rad/s")
    inp = _ruckig_input(q0, qd0, qdd0, limits)
    inp.target_position = q1
    inp.target_velocity = qd1
    inp.target_acceleration = np.zeros(6)
    traj = _ruckig_solve(inp, dt, "state-to-state segment")
    q, qd, qdd = _sample_ruckig(traj, dt)
    q[-1], qd[-1], qdd[-1] = q1, qd1, 0.0  # exact end state (sampling error is ~1e-15)
    return JointTrajectory(dt, q, qd, qdd)


def ruckig_brake(q0, qd0, qdd0, limits: JointLimits, dt: float) -> JointTrajectory:
    """Jerk-limited time-optimal stop from a moving state (velocity interface to zero); ends at rest."""
    inp = _ruckig_input(_finite("q0", q0), _finite("qd0", qd0), _finite("qdd0", qdd0), limits)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.target_velocity = np.zeros(6)
    inp.target_acceleration = np.zeros(6)
    traj = _ruckig_solve(inp, dt, "brake")
    q, qd, qdd = _sample_ruckig(traj, dt)
    qd[-1], qdd[-1] = 0.0, 0.0
    return JointTrajectory(dt, q, qd, qdd)


def toppra_path(path: toppra.interpolator.AbstractGeometricPath, limits: JointLimits, dt: float,
                sd_end: float = 0.0, extra_velocity: np.ndarray | None = None,
                extra_acceleration: np.ndarray | None = None, gridpoints: int = 100, sd_start: float = 0.0
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Time-optimally parametrise ``path`` (dimension 6, or 6 + extra) with TOPP-RA.

    ``extra_velocity``/``extra_acceleration`` bound path dimensions beyond the six joints (e.g. the
    arclength of a Cartesian line, to cap the TCP speed). The path starts with path velocity ``sd_start`` and
    ends with ``sd_end``. Starting at rest, it returns (q, qd, qdd, duration) sampled on an end-aligned grid
    t_k = T - (N - k) dt, so the path end falls exactly on the last tick; the sample before t = 0
    (at most one period) holds the start at rest. Starting moving, both ends must fall on a tick: the N + 1
    samples are taken at t_k = k T / N, N = ceil(T / dt), and played at period dt, a motion stretched by
    N dt / T < 1 + dt / T (velocities scaled by T / (N dt), accelerations by its square); the returned
    duration is N dt.
    """
    vel = np.concatenate([limits.velocity * RUCKIG_VELOCITY_SCALE,
                          [] if extra_velocity is None else extra_velocity])
    acc = np.concatenate([limits.acceleration * TOPPRA_ACCELERATION_SCALE,
                          [] if extra_acceleration is None else extra_acceleration])
    constraints = [toppra.constraint.JointVelocityConstraint(np.stack([-vel, vel], axis=1)),
                   toppra.constraint.JointAccelerationConstraint(np.stack([-acc, acc], axis=1))]
    grid = np.linspace(path.path_interval[0], path.path_interval[1], gridpoints + 1)
    instance = toppra.algorithm.TOPPRA(constraints, path, gridpoints=grid, parametrizer="ParametrizeConstAccel")
    traj = instance.compute_trajectory(sd_start, sd_end)
    if traj is None:
        code = getattr(instance.problem_data, "return_code", "unknown")
        raise TrajectoryGenerationFailed(f"TOPP-RA found no parametrisation (return code {code}, "
                                         f"end path velocity {sd_end:.4g})")
    T = float(traj.duration)
    n = int(np.ceil(T / dt - 1e-9))
    if sd_start > 0:
        n = max(n, 1)
        ts, scale = np.linspace(0.0, T, n + 1), T / (n * dt)
        return traj(ts), traj(ts, 1) * scale, traj(ts, 2) * scale ** 2, n * dt
    ts = np.clip(T - (n - np.arange(n + 1)) * dt, 0.0, T)
    q, qd, qdd = traj(ts), traj(ts, 1), traj(ts, 2)
    before = T - (n - np.arange(n + 1)) * dt < 0
    qd[before], qdd[before] = 0.0, 0.0
    return q, qd, qdd, T
