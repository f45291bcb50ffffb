"""The cell as the pick-and-throw loop sees it: a robot, a gripper, two RGB-D cameras, a clock, resets.

``SimCellIO`` wraps the simulated cell. The real cell (``--driver ur``) provides the same attributes from
``drivers.ur``; the loop in ``tossingbot.loop.pick_and_throw`` does not know which it has.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.pybullet.cell import SimCell
from tossingbot.cell.config import Cell
from tossingbot.cell.sim_spec import sim_spec

SETTLE_SPEED = 0.02  # m/s: thrown objects slower than this have come to rest
SETTLE_TIMEOUT = 2.5  # s


@dataclass
class Truth:
    """Simulator truth about a throw, logged beside the tracker's estimate for evaluation only."""

    box: int | None
    rest_point: list[float] | None
    object: str | None
    grasp_in_object: list[float] | None = None  # the TCP (fingertip midpoint) at the grasp, in the object's own
    #   frame (m; the frame its shape's parts are given in, drivers/pybullet/objects.py): Fig. 9-10 histograms


class SimCellIO:
    """The simulated cell for the app: objects from ``objects`` (sets or URDF paths), ``n`` per bin fill."""

    driver = "sim"
    # reading a camera inside the servo loop costs no robot time: simulated time stands still while it renders
    frames_in_control_loop = True

    def __init__(self, cell: Cell, seed: int = 0, objects=("seen",), n_objects: int = 12, noise: bool = False,
                 drag_coefficient: float = 0.0, side_pose: np.ndarray | None = None):
        self.cell = cell
        self.sim = SimCell(sim_spec(cell, seed), noise=noise, drag_coefficient=drag_coefficient)
        self.robot = self.sim.robot
        self.gripper = self.sim.gripper
        self.side = self.sim.cameras["side"]
        self.overhead = self.sim.cameras["overhead"]
        # the pose the heightmaps use: a calibration's estimate when given, else simulator truth
        self.side_pose = self.side.extrinsics if side_pose is None else np.asarray(side_pose, dtype=float)
        self.objects, self.n_objects = list(objects), n_objects
        self.held: int | None = None
        self.grasp_in_object: list[float] | None = None

    def now(self) -> float:
        return self.robot.getTimestamp()

    def wait(self, seconds: float) -> None:
        self.robot.wait(seconds)

    def reset_if_empty(self, force: bool = False) -> bool:
        """Refill the bin when no object is left in it (or always, with ``force``); True if it refilled."""
        if force:
            self.sim.clear_objects()
            self.sim.drop_objects(self.objects, self.n_objects)
            return True
        return self.sim.refill_if_empty(self.objects, self.n_objects)

    def note_grasp(self) -> None:
        """Remember which object is in the fingers (truth, for the evaluation log)."""
        held = [b for b in self.sim.objects if self.sim.in_contact_with_gripper(b)]
        self.held = held[0] if held else None
        self.grasp_in_object = None if self.held is None else self.sim.point_in_object(
            self.held, self.robot.getActualTCPPose()[:3]).tolist()

    def settle(self) -> None:
        """Let thrown objects come to rest (simulated time passes; the arm holds)."""
        t_end = self.now() + SETTLE_TIMEOUT
        self.wait(0.3)
        while self.now() < t_end:
            if self.held is None or np.linalg.norm(self.sim.object_velocity(self.held)) < SETTLE_SPEED:
                break
            self.wait(0.05)

    def truth(self) -> Truth:
        if self.held is None or self.held not in self.sim.objects:
            return Truth(None, None, None)
        pos, _ = self.sim.object_pose(self.held)
        top = float(self.cell.boxes.targets[0][2])
        box = self.sim.box_of(pos) if pos[2] < top else None
        return Truth(box, pos.tolist(), self.sim.objects[self.held], self.grasp_in_object)

    def close(self) -> None:
        self.sim.close()
