"""The gripper as the planners see it: one source of truth for the tool centre point (TCP).

The TCP is the midpoint between the fingertips of the parallel-jaw gripper (the paper's grasp and release
point). It is a fixed transform from the URDF ``tool0`` frame (the UR flange: z out of the flange).
The fingers close along the ``tool0`` y axis, so "the axis between the fingertips" is tool0's y axis.
The simulator's gripper URDF (drivers/pybullet) is generated from these same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GripperGeometry:
    """Dimensions of a parallel-jaw gripper mounted on ``tool0``; metres and seconds.

    Attributes:
        name: label for logs.
        tcp_offset: distance along tool0 z from the flange to the fingertip midpoint (m).
        max_opening: distance between the fingertips when fully open (m).
        finger_length: length of each finger from its knuckle to the tip (m).
        body_length: length of the gripper body from the flange to the finger knuckles (m);
            tcp_offset = body_length + finger_length.
        finger_thickness: finger pad thickness along the closing axis (m), outside ``max_opening``.
        finger_depth: finger pad extent across the closing axis (along tool0 x) (m).
        close_time: time from a close command until the fingers have closed on a 4 cm object (s).
        open_latency: time from an open command until the fingers have separated enough to
            release the object (s); the throw planner commands the opening this much early. The simulated
            gripper is built to open with this latency (``drivers.pybullet.spec.GripperSpec.from_geometry``),
            so the simulator, the loop in it and the offline planners (``plan-throw``, the benches) agree.
    """

    name: str = "rg2"
    tcp_offset: float = 0.195
    max_opening: float = 0.110
    finger_length: float = 0.055
    body_length: float = 0.140
    finger_thickness: float = 0.008
    finger_depth: float = 0.022
    close_time: float = 0.20
    # the simulated RG2's: its 0.055 s command delay (tool IO + controller) plus 5 mm of fingertip separation at
    # 0.25 m/s per finger (2 x 2.5 mm, 0.010 s), the latency the loop has always thrown with in the simulator;
    # a real gripper's measured latency is the cell file's [driver.ur] gripper_latency (tossingbot.cell.ur_io)
    open_latency: float = 0.065

    def __post_init__(self) -> None:
        for field in ("tcp_offset", "max_opening", "finger_length", "body_length", "finger_thickness", "finger_depth",
                      "close_time", "open_latency"):
            v = getattr(self, field)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"GripperGeometry.{field} must be finite and >= 0, got {v!r}")
        if abs(self.body_length + self.finger_length - self.tcp_offset) > 1e-9:
            raise ValueError(
                f"GripperGeometry: body_length + finger_length = {self.body_length + self.finger_length} m "
                f"must equal tcp_offset = {self.tcp_offset} m")


RG2 = GripperGeometry()
"""An OnRobot RG2-like gripper (110 mm stroke), the paper's real gripper."""


def tcp_in_tool0(gripper: GripperGeometry = RG2) -> np.ndarray:
    """4x4 homogeneous transform from ``tool0`` to the TCP (pure translation along tool0 z)."""
    T = np.eye(4)
    T[2, 3] = gripper.tcp_offset
    return T


GRIPPER_GEOMETRIES: dict[str, GripperGeometry] = {"rg2": RG2}
"""The gripper geometries by the name a cell file gives (``[gripper] name``)."""


def gripper_geometry(name: str) -> GripperGeometry:
    """The geometry of the gripper called ``name`` (a key of ``GRIPPER_GEOMETRIES``); ``ValueError`` naming the
    known ones for another name."""
    try:
        return GRIPPER_GEOMETRIES[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown gripper {name!r}; known: {', '.join(sorted(GRIPPER_GEOMETRIES))}") from None
