"""Joint limits of the arm: one dataclass and the documented UR5 profile.

Units: rad, rad/s, rad/s^2, rad/s^3; arrays in the order of ``planning.kinematics.JOINT_NAMES``.

The UR5 profile (``UR5_LIMITS``):
- position: the URDF's (+-2 pi; elbow +-pi).
- velocity: pi rad/s on every joint (UR5 datasheet: 180 deg/s on all joints).
- acceleration: Universal Robots publish none. 15 rad/s^2 on base, shoulder and elbow and 25 rad/s^2 on
  the wrists. The shoulder's 150 N m must also hold the arm against gravity (about 60 N m outstretched
  with a 0.5 kg payload) and the outstretched arm's inertia about the shoulder is about 3.5 kg m^2, which
  leaves roughly 25 rad/s^2: 15 keeps a 40 % torque reserve for the servo loop. The wrists (28 N m) move
  far less inertia. Both stay under ur_rtde's client-side cap of 40 rad/s^2.
- jerk: 20 x the acceleration (300 and 500 rad/s^3), a 50 ms ramp to full acceleration: smooth
  enough for the UR's joint position loop and for servoJ's look-ahead filter (30-200 ms) to track,
  while costing under 30 ms per throw against an unbounded jerk.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planning.errors import InvalidInput

UR_RTDE_MAX_ACCELERATION = 40.0  # rad/s^2, ur_rtde's client-side cap
UR_RTDE_MAX_VELOCITY = 3.14  # rad/s, ur_rtde's client-side cap for moveJ/speedJ


def _arr(x) -> np.ndarray:
    return np.array(x, dtype=float).reshape(-1)


@dataclass(frozen=True, eq=False)
class JointLimits:
    """Per-joint limits (6 each). Validated on construction; equal (and hash alike) when all values are."""

    position_min: np.ndarray
    position_max: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    name: str = field(default="custom")

    def __post_init__(self) -> None:
        for f in ("position_min", "position_max", "velocity", "acceleration", "jerk"):
            a = _arr(getattr(self, f))
            object.__setattr__(self, f, a)
            if a.shape != (6,):
                raise InvalidInput(f"JointLimits.{f} must have 6 entries, got {a.shape[0]}")
            if not np.all(np.isfinite(a)):
                raise InvalidInput(f"JointLimits.{f} must be finite, got {a.tolist()}")
        for f in ("velocity", "acceleration", "jerk"):
            a = getattr(self, f)
            if np.any(a <= 0):
                raise InvalidInput(f"JointLimits.{f} must be > 0, got {a.tolist()}")
        if np.any(self.position_min >= self.position_max):
            raise InvalidInput(f"JointLimits.position_min {self.position_min.tolist()} must be below "
                               f"position_max {self.position_max.tolist()}")
        if np.any(self.acceleration > UR_RTDE_MAX_ACCELERATION):
            raise InvalidInput(f"JointLimits.acceleration {self.acceleration.tolist()} exceeds ur_rtde's "
                               f"{UR_RTDE_MAX_ACCELERATION} rad/s^2")

    def _key(self) -> tuple:
        return tuple(tuple(getattr(self, f).tolist())
                     for f in ("position_min", "position_max", "velocity", "acceleration", "jerk"))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, JointLimits) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def scaled(self, velocity: float = 1.0, acceleration: float = 1.0, jerk: float = 1.0) -> JointLimits:
        """A copy with velocity/acceleration/jerk multiplied by the given factors (e.g. a slow mode)."""
        return JointLimits(self.position_min, self.position_max, self.velocity * velocity,
                           self.acceleration * acceleration, self.jerk * jerk, name=f"{self.name}-scaled")

    def to_dict(self) -> dict:
        """The ARCHITECTURE contract: {position: [[min, max] x 6], velocity, acceleration, jerk}."""
        return {"position": np.stack([self.position_min, self.position_max], axis=1).tolist(),
                "velocity": self.velocity.tolist(), "acceleration": self.acceleration.tolist(),
                "jerk": self.jerk.tolist()}


UR5_LIMITS = JointLimits(
    position_min=[-2 * np.pi, -2 * np.pi, -np.pi, -2 * np.pi, -2 * np.pi, -2 * np.pi],
    position_max=[2 * np.pi, 2 * np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi],
    velocity=[np.pi] * 6,
    acceleration=[15.0, 15.0, 15.0, 25.0, 25.0, 25.0],
    jerk=[300.0, 300.0, 300.0, 500.0, 500.0, 500.0],
    name="ur5",
)

PROFILES = {"ur5": UR5_LIMITS}


def limits_profile(name: str) -> JointLimits:
    """A named limits profile (``ur5``)."""
    try:
        return PROFILES[name]
    except KeyError:
        raise InvalidInput(f"unknown limits profile {name!r}; known: {sorted(PROFILES)}") from None


START_TOLERANCE = 1e-3  # of a limit: a planned state a time-optimal segment left at its limit is a valid start


def check_start_motion(limits: JointLimits, qd, qdd) -> None:
    """``InvalidInput`` naming the joint, its value and the limit when a start velocity (rad/s) or acceleration
    (rad/s^2) is beyond ``limits`` (a planner cannot start from a state the arm may not be in)."""
    for name, a, lim, unit in (("start_qd", qd, limits.velocity, "rad/s"),
                               ("start_qdd", qdd, limits.acceleration, "rad/s^2")):
        a = np.asarray(a, dtype=float)
        over = np.abs(a) > lim * (1 + START_TOLERANCE)
        if np.any(over):
            j = int(np.argmax(over))
            raise InvalidInput(f"{name}[{j}] = {a[j]:.4f} {unit} is beyond the joint's limit +-{lim[j]:.4f} {unit} "
                               f"('{limits.name}')")
