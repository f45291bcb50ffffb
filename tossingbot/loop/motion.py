"""The loop's motions on a cell: stream a planned trajectory with its events, recover from a protective stop.

Every plan starts from the robot's *target* joints (what its servo holds after the last stream), not the measured
ones: a loaded arm sags by up to ~0.01 rad, and a first servo target that far from the last one would be a
velocity jump the controller refuses.
"""

from __future__ import annotations

import numpy as np

from drivers import profile
from drivers.interface import DriverError
from drivers.streaming import StreamLimits, stream_trajectory
from planning.trajectory import JointTrajectory
from tossingbot.cell.io import CellIO

BACK_OFF = 0.05  # m the TCP backs off upwards after a protective stop
BACK_OFF_SPEED = 0.1  # m/s and m/s^2 of that move
BACK_OFF_ACCELERATION = 0.5


def stream(cell_io: CellIO, traj: JointTrajectory, limits: StreamLimits, actions: dict, after_tick=None,
           hand_over=None, start_velocity=None) -> float:
    """Stream ``traj`` to the cell's robot, firing ``actions[name]()`` at the trajectory's event ``name`` (those it
    has) and ``after_tick(k)`` after each control period; returns the robot time it took (s). ``hand_over`` and
    ``start_velocity``: a stream that ends moving, and one that continues it (``stream_trajectory``)."""
    events: dict[int, list] = {}
    for name, fire in actions.items():
        if name in traj.events:
            events.setdefault(traj.events[name], []).append((name, fire))
    t0 = cell_io.now()
    with profile.section("motion"):
        stream_trajectory(cell_io.robot, traj.q, traj.dt, limits, events, realtime=cell_io.realtime,
                          after_tick=after_tick, stall_periods=cell_io.stall_periods, hand_over=hand_over,
                          start_velocity=start_velocity)
    return cell_io.now() - t0


def recover(robot) -> None:
    """After a protective stop: wait out the controller, unlock, back off ``BACK_OFF`` upwards."""
    if robot.isProtectiveStopped():
        robot.recover()
        pose = np.array(robot.getActualTCPPose())
        pose[2] += BACK_OFF
        try:
            robot.moveL(pose.tolist(), BACK_OFF_SPEED, BACK_OFF_ACCELERATION)
        except DriverError:
            robot.recover()
