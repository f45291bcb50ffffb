"""Build the simulated cell (``drivers.pybullet``) from a cell TOML file and ``planning.tool``'s gripper."""

from __future__ import annotations

from pathlib import Path

from drivers.pybullet.cell import SimCell
from drivers.pybullet.robot import SimRobot
from drivers.pybullet.spec import BoxSpec, CameraSpec, GripperSpec, SimCellSpec
from planning.tool import gripper_geometry
from tossingbot.cell.config import DEFAULT_CELL, Cell, load_cell

D415_DEPTH_NOISE = 0.0015  # m at 1 m (RMS error grows with z^2; D415 spec: < 2 % at 2 m)
D415_PIXEL_NOISE = 2.0  # std on the 0-255 scale


def sim_spec(cell: Cell, seed: int = 0) -> SimCellSpec:
    """The simulator's description of ``cell``."""
    g = gripper_geometry(cell.gripper)
    settings = dict(cell.sim)  # the cell file's optional [sim] settings
    pads = {"spinning_friction": settings.pop("finger_spinning_friction")} if "finger_spinning_friction" in settings \
        else {}
    gripper = GripperSpec.from_geometry(g, **pads)  # dimensions and open latency: the planner's numbers
    b = cell.boxes
    boxes = tuple(BoxSpec(float(t[0]), float(t[1]), float(y), b.size[0], b.size[1], b.size[2], b.wall)
                  for t, y in zip(b.targets, b.yaw, strict=True))
    cams = tuple(CameraSpec(name, tuple(cam.position), tuple(cam.look_at), tuple(cam.up), cam.width, cam.height,
                            cam.fx, cam.fy, cam.cx, cam.cy, cam.near, cam.far, D415_DEPTH_NOISE, D415_PIXEL_NOISE)
                 for name, cam in cell.cameras.items())
    lim = cell.limits
    return SimCellSpec(table_height=cell.table_height, workspace_x=cell.workspace.x, workspace_y=cell.workspace.y,
                       bin_wall_height=cell.workspace.wall_height,
                       boxes=boxes, cameras=cams, gripper=gripper, dt=cell.dt,
                       joint_position_min=tuple(lim.position_min), joint_position_max=tuple(lim.position_max),
                       joint_velocity_max=tuple(lim.velocity), home=tuple(cell.home), gravity=cell.release.gravity,
                       seed=seed, **settings)


def build_sim_cell(cell_path: str | Path | None = None, seed: int = 0, noise: bool = False,
                   drag_coefficient: float = 0.0) -> SimCell:
    """A simulated cell for the TOML file (default ``configs/sim.toml``)."""
    cell = load_cell(cell_path or DEFAULT_CELL)
    return SimCell(sim_spec(cell, seed), noise=noise, drag_coefficient=drag_coefficient)


def build_sim_robot(cell_path: str | Path | None = None, seed: int = 0) -> SimRobot:
    """The simulated robot of a fresh cell (the cell stays alive as ``robot.cell``)."""
    sim = build_sim_cell(cell_path, seed)
    sim.robot.cell = sim  # keep the PyBullet client referenced by whoever holds the robot
    return sim.robot


SIM_ROBOT_FACTORY = f"{__name__}:{build_sim_robot.__name__}"
"""``build_sim_robot`` as ``module:function``: the backing robot the UR emulator's subprocess builds
(``drivers.ursim.process.emulator_process(robot_factory=...)``, ``python -m drivers.ursim --robot-factory``)."""
