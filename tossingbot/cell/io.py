"""The cell as the pick-and-throw loop sees it: the ``CellIO`` contract, and the simulator ``Truth`` it may log.

``tossingbot.loop.pick_and_throw.PickAndThrow`` uses a cell through these members only; it never asks which
cell it has. Two implement it: ``tossingbot.cell.sim_io.SimCellIO`` (the PyBullet cell) and
``tossingbot.cell.ur_io.URCellIO`` (a UR over ur_rtde, or its emulator ``drivers.ursim``);
``tossingbot.cell.drivers.CELL_IO_BUILDERS`` builds either by its driver name.

Units: metres, radians, seconds. Frame: the robot base frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from drivers.interface import Gripper, RGBDCamera, RobotControl, RobotReceive


@dataclass
class Truth:
    """Simulator truth about a throw, logged beside the tracker's estimate for evaluation only.

    Attributes:
        box: the box the object came to rest in (index into the cell's boxes), or None (outside every box).
        rest_point: where the object came to rest, [x, y, z] (m, base frame), or None (no object held).
        object: the held object's name (``drivers.pybullet.objects``), or None.
        grasp_in_object: the TCP (fingertip midpoint) at the grasp, in the object's own frame (m; the frame its
            shape's parts are given in, ``drivers/pybullet/objects.py``; for a URDF object, the frame at its centre
            of mass over all links, in its base link's orientation): the Fig. 9-10 histograms.
        crossing_point: where the object's centre of mass first came down through the boxes' top height once
            the gripper was commanded open after the grasp (the release), [x, y, z] (m, base frame; interpolated
            between control periods), or None (it never did): the landing the residual label should see, against
            which a method's landing error is measured.
    """

    box: int | None
    rest_point: list[float] | None
    object: str | None
    grasp_in_object: list[float] | None = None
    crossing_point: list[float] | None = None


@dataclass
class GraspAim:
    """Simulator truth about where a grasp went on the object it went for, held or not, in that object's frame as
    it lay just before the grasp (``CellIO.note_aim``): the evaluation's failed grasps by place and angle.

    Attributes:
        in_object: the grasp point (the TCP's target) in the object's own frame (m; ``Truth.grasp_in_object``'s
            frame), [x, y, z].
        angle: the fingers' closing direction against the object's x axis (its long axis, for the seen objects),
            both projected on the horizontal plane (rad, in [0, pi): pi/2 is across the long axis, 0 along it).
        x_axis_z: the z component of the object's x axis (0: lying flat along the floor; +-1: standing on end).
    """

    in_object: list[float]
    angle: float
    x_axis_z: float


def grasp_aim(in_object, rotation, theta: float) -> GraspAim:
    """``GraspAim`` from the grasp point in the object's frame (3,), m; the object's rotation in the base frame
    (3, 3); and the fingers' closing direction ``theta`` (rad about the base z axis)."""
    x_axis = np.asarray(rotation, dtype=float)[:, 0]
    angle = float(np.mod(theta - np.arctan2(x_axis[1], x_axis[0]), np.pi))
    return GraspAim([float(v) for v in in_object], 0.0 if np.isclose(angle, np.pi) else angle, float(x_axis[2]))


class CellRobot(RobotControl, RobotReceive, Protocol):
    """The arm as the loop drives it: ur_rtde's control and receive interfaces, plus a recovery."""

    def recover(self) -> None:
        """After a protective stop: wait out the controller (5 s after the stop), unlock, carry on."""


@runtime_checkable
class CellIO(Protocol):
    """What the pick-and-throw loop needs of a cell.

    Attributes:
        robot: the arm (``CellRobot``): joint targets in rad, TCP poses in m and rad (base frame).
        gripper: the parallel-jaw gripper (``drivers.interface.Gripper``); its ``actuation_latency`` (s) is the
            release latency the loop's throws are planned with.
        side: the side RGB-D camera (``drivers.interface.RGBDCamera``) the heightmaps are made from.
        overhead: the overhead RGB-D camera the landing tracker watches the boxes with (its ``extrinsics``: its
            camera-to-base pose, 4x4, m).
        side_pose: the side camera's camera-to-base pose (4x4 homogeneous, m) the heightmaps use: a
            calibration's estimate, or on a simulator without one, the simulator's truth.
    """

    robot: CellRobot
    gripper: Gripper
    side: RGBDCamera
    overhead: RGBDCamera
    side_pose: np.ndarray

    @property
    def realtime(self) -> bool:
        """Whether trajectories stream in real time (one servo target per control period, paced by the wall
        clock and checked for stalls): False in the simulator (each target steps the physics), True on a UR."""

    @property
    def frames_in_control_loop(self) -> bool:
        """Whether a camera may be read between two servo targets of a streamed trajectory (the fall of a throw
        filmed while the arm returns): True where a read costs no robot time (the simulator's clock stands still
        while it renders), False where a read blocks (a D415 frame every 33 ms)."""

    @property
    def has_truth(self) -> bool:
        """Whether a simulator stands behind the cell (the PyBullet cell, or the UR emulator's): ``truth()`` and
        ``grasp_object()`` then answer from it; False on a real cell."""

    @property
    def stall_periods(self) -> int:
        """Control periods a real-time stream may fall behind by before the arm is stopped (``DriverError``);
        unused where ``realtime`` is False."""

    def now(self) -> float:
        """The robot's clock (s): simulated time, or the controller's timestamp."""

    def wait(self, seconds: float) -> None:
        """Let ``seconds`` (s) of robot time pass, the arm holding its target."""

    def reset_if_empty(self, force: bool = False, before: Callable[[], None] | None = None) -> bool:
        """Refill the bin when no object is left in it (or, with ``force``, after a run of failed grasps reset
        it anyway); True if the bin was reset. ``before`` (if given) is called once before the bin is reset (the
        loop finishes tracking a landing whose object a reset would remove); a cell that cannot tell beforehand
        whether it will reset calls it first."""

    def will_reset(self, force: bool = False) -> bool | None:
        """Whether ``reset_if_empty(force)`` would reset the bin now, where the cell can tell without looking and
        without moving anything (the simulator); None where it cannot (a real cell looks)."""

    def note_grasp(self) -> None:
        """Called once the fingers hold something: remember what, for ``truth()`` (a no-op without truth)."""

    def grasp_object(self, position) -> str | None:
        """Simulator truth, for evaluation only, asked after every executed grasp, held or not: the name of the
        object a grasp at ``position`` (x, y, z, m, base frame) went for (the one in the fingers, else the one
        nearest it; ``drivers.pybullet.bin.grasped_object``), None when no object was near it (or ``has_truth``
        is False: a real cell)."""

    def note_aim(self) -> None:
        """Called just before each grasp moves: remember where the objects lie, for ``grasp_aim()`` (a no-op
        without truth)."""

    def grasp_aim(self, position, theta: float) -> GraspAim | None:
        """Simulator truth, for evaluation only, asked after every executed grasp beside ``grasp_object``: where
        the grasp at ``position`` (m, base frame), closing along ``theta`` (rad about the base z axis), went on the
        object it went for, in that object's frame at ``note_aim()`` (``GraspAim``); None when it went for no
        object, or without truth (a real cell)."""

    def settle(self) -> None:
        """Let a thrown object come to rest before the overhead camera's after-image (robot time passes; the
        arm holds)."""

    def at_rest(self, since: float, box_only: bool = False) -> bool:
        """Whether a thrown object has come to rest, asked without waiting (the arm may be moving): what
        ``settle()`` waits for had it been called at robot time ``since`` (s, ``now()``'s clock). ``box_only``:
        only the box it ends in is asked for, not its rest point; a cell that can tell (the simulator) then also
        answers True once the object can no longer enter or leave a box; one that cannot answers as without."""

    def stop_reason(self) -> str | None:
        """Why the arm's last protective stop happened, where the cell can tell (the simulator names the contact
        that stopped it), else None (a UR's controller does not say through RTDE)."""

    def truth(self) -> Truth | None:
        """The simulator's truth about the last throw, or None where there is no simulator (a real cell)."""

    def close(self) -> None:
        """Release the cell (simulator, connections, cameras); safe to call twice."""
