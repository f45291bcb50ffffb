"""The simulated parallel-jaw gripper (RG2-like): two prismatic fingers driven by force-limited motors.

A command takes effect ``command_delay`` seconds after it is issued (the tool-IO and controller delay of
a real RG2), then the fingers move at ``finger_speed`` until they reach their target or stop on an
object (the motor force is limited to ``force``). The two fingers are coupled, as an RG2's linkage (and a
Robotiq's) couples them: a gear constraint keeps their openings equal, so the finger that touches an
object first pushes it towards the middle until both hold it, centred between the fingertips. The object
is held by friction only and leaves the fingers on its own when they open.
"""

from __future__ import annotations

import pybullet as p

from drivers.interface import GripperError
from drivers.pybullet.robot import SimRobot
from drivers.pybullet.spec import GripperSpec

HOLD_MIN_WIDTH = 0.002  # m: closed with the fingers at least this far apart = holding something
SETTLE_SPEED = 1e-3  # m/s: fingers slower than this have stopped
COUPLING_FORCE = 1000.0  # N: the gear constraint between the fingers (far above the motors' force: rigid)
COUPLING_ERP = 0.2  # per step: how much of a position error between the fingers the constraint corrects
CLOSE_TIMEOUT = 2.0  # s


class SimGripper:
    """Implements ``drivers.interface.Gripper`` in the simulated cell."""

    def __init__(self, client: int, body: int, fingers: tuple[int, int], spec: GripperSpec, robot: SimRobot):
        self._c, self._body, self._fingers, self._spec, self._robot = client, body, fingers, spec, robot
        self._pending: tuple[float, float] | None = None  # (time to apply, half-width target)
        self._target = spec.max_opening / 2
        self._closed = False
        robot.add_pre_period_hook(self._update)
        # both prismatic joints open along their own +axis (mirrored): a gear ratio of -1 keeps them equal. A gear
        # constraint alone couples velocities only; the openings then drift apart (under the throw's accelerations,
        # or when one finger meets a joint limit first) and stay apart, e.g. "closed" at 3 mm on nothing. The
        # position target (equal openings) with an ERP corrects that drift.
        coupling = p.createConstraint(body, fingers[0], body, fingers[1], p.JOINT_GEAR, [0, 1, 0], [0, 0, 0],
                                      [0, 0, 0], physicsClientId=client)
        p.changeConstraint(coupling, gearRatio=-1.0, maxForce=COUPLING_FORCE, relativePositionTarget=0.0,
                           erp=COUPLING_ERP, physicsClientId=client)
        self._drive(self._target)

    @property
    def actuation_latency(self) -> float:
        """Command delay plus the time to open ``spec.RELEASE_OPENING`` (5 mm: the fingers then clear a held
        object) (s): ``GripperSpec.open_latency``, built from ``planning.tool.GripperGeometry.open_latency``."""
        return self._spec.open_latency

    def open(self, blocking: bool = True) -> None:
        self._command(self._spec.max_opening / 2, closed=False, blocking=blocking)

    def close(self, blocking: bool = True) -> None:
        self._command(0.0, closed=True, blocking=blocking)

    def width(self) -> float:
        """Distance between the fingertips (m)."""
        return sum(s[0] for s in p.getJointStates(self._body, list(self._fingers), physicsClientId=self._c))

    @property
    def commanded_closed(self) -> bool:
        """Whether the last command was ``close()`` (from that call on, before the fingers move; until ``open()``)."""
        return self._closed

    def is_holding(self) -> bool:
        return self._closed and self._pending is None and self.width() > HOLD_MIN_WIDTH

    def _command(self, half_width: float, closed: bool, blocking: bool) -> None:
        self._closed = closed
        self._pending = (self._robot.time + self._spec.command_delay, half_width)
        if blocking:
            t_end = self._robot.time + self._spec.command_delay + CLOSE_TIMEOUT
            settled = 0
            while self._robot.time < t_end:
                self._robot.step_period()
                moving = any(abs(s[1]) > SETTLE_SPEED
                             for s in p.getJointStates(self._body, list(self._fingers), physicsClientId=self._c))
                settled = settled + 1 if (self._pending is None and not moving) else 0
                if settled >= 5:
                    return
            raise GripperError(f"gripper did not settle within {CLOSE_TIMEOUT} s")

    def _update(self, t: float) -> None:
        if self._pending is not None and t + 1e-12 >= self._pending[0]:
            self._target = self._pending[1]
            self._pending = None
            self._drive(self._target)

    def _drive(self, half_width: float) -> None:
        for j in self._fingers:
            p.setJointMotorControl2(self._body, j, p.POSITION_CONTROL, targetPosition=half_width,
                                    force=self._spec.force, maxVelocity=self._spec.finger_speed,
                                    positionGain=0.2, velocityGain=1.0, physicsClientId=self._c)
