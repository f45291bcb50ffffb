"""The simulated cell for the pick-and-throw loop: ``SimCellIO`` implements ``tossingbot.cell.io.CellIO``.

The real cell (``--driver ur``, ``tossingbot.cell.ur_io.URCellIO``) implements the same contract; the loop in
``tossingbot.loop.pick_and_throw`` does not know which it has. Only ``SimCellIO`` has ``sim_cell``, the
simulator itself, for callers that need more than the contract (videos, scripted scenes).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from drivers.pybullet.bin import grasped_object, grasped_object_name, held_object, refill_bin, rest_truth
from drivers.pybullet.camera import SimCamera
from drivers.pybullet.cell import SimCell
from drivers.pybullet.gripper import SimGripper
from drivers.pybullet.robot import SimRobot
from tossingbot.cell.config import Cell
from tossingbot.cell.io import GraspAim, Truth, grasp_aim
from tossingbot.cell.sim_spec import sim_spec

SETTLE_SPEED = 0.02  # m/s: thrown objects slower than this have come to rest
SETTLE_TIMEOUT = 2.5  # s
SETTLE_MIN = 0.3  # s: the shortest settle
ON_TABLE = 0.06  # m: a thrown object's centre this near the table top (or below it) lies on the table, or fell off


class SimCellIO:
    """The simulated cell (``tossingbot.cell.io.CellIO``): objects from ``objects`` (sets or URDF paths),
    ``n_objects`` per bin fill; ``side_pose`` (4x4, m): the side camera's pose the heightmaps use (default: the
    simulator's truth). ``sim_cell`` is the ``drivers.pybullet.cell.SimCell`` behind it."""

    robot: SimRobot
    gripper: SimGripper  # its actuation_latency is planning.tool's GripperGeometry.open_latency (sim_spec)
    side: SimCamera
    overhead: SimCamera
    side_pose: np.ndarray  # 4x4 camera-to-base (m) the heightmaps use
    sim_cell: SimCell  # the simulator itself: only the simulated cell has one

    # each servo target steps the physics: simulated time, no wall clock to keep up with
    realtime = False
    # reading a camera inside the servo loop costs no robot time: simulated time stands still while it renders
    frames_in_control_loop = True
    # the simulator's truth: which object a grasp went for, where a thrown one came to rest
    has_truth = True
    # control periods; only a real-time stream can stall (drivers.streaming), so the simulator never uses it
    stall_periods = 5

    def __init__(self, cell: Cell, seed: int = 0, objects=("seen",), n_objects: int = 12, noise: bool = False,
                 drag_coefficient: float = 0.0, side_pose: np.ndarray | None = None):
        self.cell = cell
        self.sim_cell = SimCell(sim_spec(cell, seed), noise=noise, drag_coefficient=drag_coefficient)
        self.robot = self.sim_cell.robot
        self.gripper = self.sim_cell.gripper
        self.side = self.sim_cell.cameras["side"]
        self.overhead = self.sim_cell.cameras["overhead"]
        # the pose the heightmaps use: a calibration's estimate when given, else simulator truth
        self.side_pose = self.side.extrinsics if side_pose is None else np.asarray(side_pose, dtype=float)
        self.objects, self.n_objects = list(objects), n_objects
        self.held: int | None = None
        self.grasp_in_object: list[float] | None = None
        self._aim_frames: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # body -> its frame at note_aim()
        self._top = float(cell.boxes.targets[0][2])  # m: the boxes' top height (truth's box test and crossing)
        self._fall_prev: np.ndarray | None = None  # the held object's position at the last control period (m)
        self._crossing: np.ndarray | None = None  # where it first came down through _top since the grasp (m)
        self.robot.add_post_period_hook(self._watch_fall)

    def now(self) -> float:
        """Simulated time (s)."""
        return self.robot.getTimestamp()

    def wait(self, seconds: float) -> None:
        """Step the physics for ``seconds`` (s) of simulated time, the arm holding its target."""
        self.robot.wait(seconds)

    def reset_if_empty(self, force: bool = False, before: Callable[[], None] | None = None) -> bool:
        """Refill the bin when no object is left in it (or always, with ``force``); True if it refilled.
        ``before`` is called first when it will refill (every object, the thrown ones too, is removed)."""
        if before is not None and (force or not self.sim_cell.objects_in_workspace()):
            before()
        return refill_bin(self.sim_cell, self.objects, self.n_objects, force)

    def will_reset(self, force: bool = False) -> bool | None:
        """Whether ``reset_if_empty(force)`` would refill the bin now: with ``force``, or no object left in it."""
        return force or not self.sim_cell.objects_in_workspace()

    def note_grasp(self) -> None:
        """Remember which object is in the fingers (truth, for the evaluation log)."""
        self.held = held_object(self.sim_cell)
        self.grasp_in_object = None if self.held is None else self.sim_cell.point_in_object(
            self.held, self.robot.getActualTCPPose()[:3]).tolist()
        self._fall_prev = self._crossing = None

    def grasp_object(self, position) -> str | None:
        """The name of the object a grasp at ``position`` (m, base frame) went for (``grasped_object``), or None."""
        return grasped_object_name(self.sim_cell, position)

    def note_aim(self) -> None:
        """Remember every object's frame now, just before a grasp moves anything (``grasp_aim``)."""
        self._aim_frames = {b: self.sim_cell.object_frame(b) for b in self.sim_cell.objects}

    def grasp_aim(self, position, theta: float) -> GraspAim | None:
        """Where a grasp at ``position`` (m, base frame) closing along ``theta`` (rad about gravity) went on the
        object it went for (``grasped_object``), in that object's frame as it lay at ``note_aim()``; None when it
        went for no object, or the object was not there then (a grasp that moved it does not move the answer)."""
        body = grasped_object(self.sim_cell, position)
        frame = self._aim_frames.get(body) if body is not None else None
        if frame is None:
            return None
        return grasp_aim(self.sim_cell.point_in_object(body, position, frame), frame[1], theta)

    def _watch_fall(self, _t: float) -> None:
        """After each control period: the first downward crossing of the boxes' top height by the object noted
        at the grasp once the gripper is commanded open (``Truth.crossing_point``: the throw's backswing may carry
        it down through that height in the fingers), linear between the two periods' positions (2 ms apart: the
        horizontal motion is linear, the vertical error under 0.1 mm)."""
        if self.gripper.commanded_closed:
            self._fall_prev = None
            return
        if self.held is None or self._crossing is not None or self.held not in self.sim_cell.objects:
            return
        pos = np.asarray(self.sim_cell.object_pose(self.held)[0], dtype=float)
        prev, self._fall_prev = self._fall_prev, pos
        if prev is not None and prev[2] > self._top >= pos[2]:
            self._crossing = prev + (prev[2] - self._top) / (prev[2] - pos[2]) * (pos - prev)

    def settle(self) -> None:
        """Let thrown objects come to rest (simulated time passes; the arm holds)."""
        t_end = self.now() + SETTLE_TIMEOUT
        self.wait(SETTLE_MIN)
        while self.now() < t_end:
            if self.held is None or np.linalg.norm(self.sim_cell.object_velocity(self.held)) < SETTLE_SPEED:
                break
            self.wait(0.05)

    def at_rest(self, since: float, box_only: bool = False) -> bool:
        """What ``settle()`` called at ``since`` (s of simulated time) waits for, asked now: at least
        ``SETTLE_MIN`` s have passed and the object noted at the grasp moves slower than ``SETTLE_SPEED`` (or has
        left the simulation), or ``SETTLE_TIMEOUT`` s have passed. ``box_only``: also once its centre is outside
        every box's footprint and within ``ON_TABLE`` of the table top or below it (rolling on the table, or
        fallen off it: it can enter no box any more, and its box, none, is final)."""
        waited = self.now() - since
        if waited < SETTLE_MIN - 1e-9:
            return False
        if waited >= SETTLE_TIMEOUT - 1e-9 or self.held is None or self.held not in self.sim_cell.objects:
            return True
        if np.linalg.norm(self.sim_cell.object_velocity(self.held)) < SETTLE_SPEED:
            return True
        if box_only:
            pos, _ = self.sim_cell.object_pose(self.held)
            return pos[2] < self.cell.table_height + ON_TABLE and self.sim_cell.box_of(pos) is None
        return False

    def stop_reason(self) -> str | None:
        """The simulator's account of the protective stop the arm is in (the contact that caused it), else None."""
        return self.robot.protective_stop_reason or None

    def truth(self) -> Truth:
        """Where the object noted at the grasp lies now (m, base frame), which box holds it (below the boxes'
        openings) and where it first came down through their top height (``Truth.crossing_point``); all None when
        nothing was noted or the object left the simulation."""
        found = rest_truth(self.sim_cell, self.held, top=self._top)
        if found is None:
            return Truth(None, None, None)
        box, pos = found
        return Truth(box, pos.tolist(), self.sim_cell.objects[self.held], self.grasp_in_object,
                     None if self._crossing is None else self._crossing.tolist())

    def close(self) -> None:
        """Disconnect the simulator."""
        self.sim_cell.close()


def sim_cell_of(io, what: str) -> SimCell:
    """The simulator behind ``io`` (a ``SimCellIO``'s ``sim_cell``), for ``what`` that needs the simulator itself;
    ``TypeError`` naming ``what`` and the cell IO's type when ``io`` is another cell (a real UR has none)."""
    if not isinstance(io, SimCellIO):
        raise TypeError(f"{what} needs the simulator (driver 'sim'); this cell is a {type(io).__name__}")
    return io.sim_cell
