"""Sampled joint trajectories: what the planners produce and the streaming executor consumes.

A ``JointTrajectory`` holds samples at a fixed control period ``dt`` (default 2 ms, 500 Hz): times
t_k = k dt (s), positions q (rad), velocities qd (rad/s) and accelerations qdd (rad/s^2), N x 6 each,
plus named events that happen on a sample (``release``, ``gripper_open_command``, ...).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planning.errors import InvalidInput, LimitViolation
from planning.kinematics import JOINT_NAMES
from planning.limits import JointLimits

DEFAULT_DT = 0.002  # s: the UR e-Series control period (500 Hz)


@dataclass
class JointTrajectory:
    """Samples of a joint trajectory at period ``dt``; ``events`` maps a name to a sample index."""

    dt: float
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    events: dict[str, int] = field(default_factory=dict)
    joint_names: tuple[str, ...] = JOINT_NAMES

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise InvalidInput(f"dt must be finite and > 0 s, got {self.dt!r}")
        self.q, self.qd, self.qdd = (np.asarray(a, dtype=float) for a in (self.q, self.qd, self.qdd))
        n = len(self.joint_names)
        for name, a in (("q", self.q), ("qd", self.qd), ("qdd", self.qdd)):
            if a.ndim != 2 or a.shape[1] != n or len(a) != len(self.q):
                raise InvalidInput(f"{name} must be N x {n} with N = {len(self.q)}, got {a.shape}")
        if len(self.q) < 1:
            raise InvalidInput("a trajectory needs at least one sample")
        for k, i in self.events.items():
            if not 0 <= i < len(self.q):
                raise InvalidInput(f"event {k!r} at sample {i} is outside 0..{len(self.q) - 1}")

    @property
    def t(self) -> np.ndarray:
        """Sample times (s), t_k = k dt."""
        return np.arange(len(self.q)) * self.dt

    @property
    def duration(self) -> float:
        """Time from the first to the last sample (s)."""
        return (len(self.q) - 1) * self.dt

    def event_time(self, name: str) -> float:
        """Time (s) of a named event."""
        return self.events[name] * self.dt

    def state(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd) at a named event."""
        i = self.events[name]
        return self.q[i], self.qd[i], self.qdd[i]

    def validate(self, limits: JointLimits, check_jerk: bool = False, rtol: float = 1e-6) -> None:
        """Raise ``LimitViolation`` naming the joint, time and value of the first sample beyond a limit.

        Checks the samples (q, qd, qdd) and their finite differences at ``dt`` (velocity from q,
        acceleration from q, and with ``check_jerk`` the jerk from qdd), so what a 500 Hz position
        stream asks of the robot is checked too, not only the planner's own derivatives.
        """
        for name, a in (("q", self.q), ("qd", self.qd), ("qdd", self.qdd)):
            if not np.isfinite(a).all():
                k, j = np.argwhere(~np.isfinite(a))[0]
                raise LimitViolation(f"{name} (non-finite)", self.joint_names[j], k * self.dt, a[k, j], np.inf)
        slack = rtol * (limits.position_max - limits.position_min)
        self._check_range("position", self.q, limits.position_min - slack, limits.position_max + slack, 0)
        checks = [("velocity", self.qd, limits.velocity, 0), ("acceleration", self.qdd, limits.acceleration, 0)]
        if len(self.q) > 1:
            checks.append(("velocity (finite difference of q)", np.diff(self.q, axis=0) / self.dt,
                           limits.velocity, 0))
        if len(self.q) > 2:
            checks.append(("acceleration (2nd difference of q)", np.diff(self.q, 2, axis=0) / self.dt ** 2,
                           limits.acceleration, 1))
        if check_jerk and len(self.q) > 1:
            checks.append(("jerk (finite difference of qdd)", np.diff(self.qdd, axis=0) / self.dt,
                           limits.jerk, 0))
        for name, a, lim, offset in checks:
            bound = lim * (1.0 + rtol)
            self._check_range(name, a, -bound, bound, offset)

    def _check_range(self, name: str, values: np.ndarray, lo: np.ndarray, hi: np.ndarray, offset: int) -> None:
        if values.min() >= lo.max() and values.max() <= hi.min():
            return  # fast path: inside the tightest bound on every joint
        bad = (values < lo) | (values > hi)
        if bad.any():
            k, j = np.argwhere(bad)[0]
            limit = hi[j] if values[k, j] > hi[j] else lo[j]
            raise LimitViolation(name, self.joint_names[j], (k + offset) * self.dt, float(values[k, j]),
                                 float(limit))

    def peak_fraction(self, limits: JointLimits) -> dict[str, float]:
        """Largest |value| / limit over all samples and joints, per quantity (1.0 = at the limit)."""
        out = {"velocity": float(np.max(np.abs(self.qd) / limits.velocity)),
               "acceleration": float(np.max(np.abs(self.qdd) / limits.acceleration))}
        if len(self.q) > 1:
            out["jerk"] = float(np.max(np.abs(np.diff(self.qdd, axis=0)) / self.dt / limits.jerk))
        span = limits.position_max - limits.position_min
        mid = 0.5 * (limits.position_max + limits.position_min)
        out["position"] = float(np.max(np.abs(self.q - mid) / (0.5 * span)))
        return out

    def to_dict(self) -> dict:
        """JSON-ready fields (``dt``, ``joint_names``, ``t``, ``q``, ``qd``, ``qdd``, ``events``)."""
        return {"dt": self.dt, "joint_names": list(self.joint_names), "t": self.t.tolist(),
                "q": self.q.tolist(), "qd": self.qd.tolist(), "qdd": self.qdd.tolist(),
                "events": dict(self.events)}


def concatenate(first: JointTrajectory, second: JointTrajectory) -> JointTrajectory:
    """Join two trajectories whose boundary sample is shared (second's sample 0 == first's last).

    Events keep their names; the second's indices are shifted. Raises if the boundary states differ.
    """
    if abs(first.dt - second.dt) > 1e-15:
        raise InvalidInput(f"cannot join trajectories with dt {first.dt} and {second.dt}")
    gap = max(np.max(np.abs(first.q[-1] - second.q[0])), np.max(np.abs(first.qd[-1] - second.qd[0])))
    if gap > 1e-9:
        raise InvalidInput(f"trajectories do not meet: boundary states differ by {gap:.3g}")
    n = len(first.q) - 1
    events = dict(first.events)
    for k, i in second.events.items():
        if k in events:
            raise InvalidInput(f"event {k!r} appears in both trajectories")
        events[k] = i + n
    return JointTrajectory(first.dt, np.vstack([first.q, second.q[1:]]), np.vstack([first.qd, second.qd[1:]]),
                           np.vstack([first.qdd[:-1], second.qdd]), events, first.joint_names)


def from_second_sample(traj: JointTrajectory) -> JointTrajectory:
    """``traj`` from its sample 1 on, its events one sample earlier (one at sample 0 stays at 0): what a stream
    that continues a moving one sends, starting one period after the state ``traj`` was planned from."""
    if len(traj.q) < 2:
        raise InvalidInput("a trajectory of one sample has nothing after its first")
    events = {k: max(0, i - 1) for k, i in traj.events.items()}
    return JointTrajectory(traj.dt, traj.q[1:], traj.qd[1:], traj.qdd[1:], events, traj.joint_names)


def hold(q: np.ndarray, duration: float, dt: float = DEFAULT_DT, event: str | None = None) -> JointTrajectory:
    """Stand still at ``q`` for ``duration`` seconds (rounded up to whole periods)."""
    n = max(1, int(np.ceil(duration / dt - 1e-9))) + 1
    q = np.tile(np.asarray(q, dtype=float), (n, 1))
    return JointTrajectory(dt, q, np.zeros_like(q), np.zeros_like(q), {event: 0} if event else {})
