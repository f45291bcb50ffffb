"""The cell IOs by driver name (``--driver``, ``RunSettings.driver``): ``CELL_IO_DRIVERS``.

- ``sim``: ``tossingbot.cell.sim_io.SimCellIO``, the PyBullet cell (a side-camera calibration file, when given,
  replaces the simulator's true side-camera pose in the heightmaps).
- ``ur``: ``tossingbot.cell.ur_io.URCellIO``, a UR over ur_rtde or its emulator ``drivers.ursim``, as the cell
  file's ``[driver.ur]`` section says; it needs the side camera's calibration file.

Each driver's module is imported when its cell IO is built (the UR one pulls in the vendor drivers).
An unknown name is a ``ValueError`` naming the known ones.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tossingbot.cell.config import Cell
from tossingbot.cell.io import CellIO


@dataclass(frozen=True)
class CellIODriver:
    """One driver name's cell IO.

    Attributes:
        build: ``build(cell, seed=, objects=, n_objects=, noise=, drag_coefficient=, calibration=)`` -> the
            connected ``CellIO``. ``seed``: the simulator's; ``objects`` / ``n_objects``: what a bin fill drops;
            ``noise`` / ``drag_coefficient``: simulated camera noise and air drag (ignored by a real cell);
            ``calibration``: the side camera's ``CameraCalibration`` file, or None.
        check: ``check(cell_path, calibration)``: raises ``ValueError`` (``ConfigError``) when a run's settings
            cannot work with this driver, before anything connects.
        simulated: whether its cell IO is a ``SimCellIO`` (with ``sim_cell``, the simulator: videos need one).
        describe: ``describe(cell_path)`` -> a line saying what the cell file tells this driver (``check-cell``),
            or None where it needs nothing beyond the cell; raises ``ConfigError`` where the file lacks it.
    """

    build: Callable[..., CellIO]
    check: Callable[[str | Path, str | None], None]
    simulated: bool
    describe: Callable[[str | Path], str | None] = lambda cell_path: None


FOCAL_TOLERANCE = 0.01  # of the cell file's fx, fy: a calibration file's focal lengths in the simulator
CENTRE_TOLERANCE = 2.0  # px: a calibration file's principal point from the cell file's, in the simulator


def sim_side_pose(path: str | Path | None, cell: Cell) -> np.ndarray | None:
    """The side camera's camera-to-base pose (4x4, m) from a calibration file (None: the simulator's truth).

    Only the pose is applied in the simulator: its rendered depth is metric and its intrinsics are the cell
    file's, so the file's intrinsics must match them (checked) and its depth scale is reported, not applied.
    """
    if not path:
        return None
    from calibration.calibration_file import CalibrationFileError, CameraCalibration

    cal = CameraCalibration.load(path)
    cam = cell.cameras.get("side")
    K = cal.intrinsics
    if cal.camera != "side":
        raise CalibrationFileError(f"calibration file {path!r}: field 'camera' = {cal.camera!r}: the heightmaps "
                                   f"need the 'side' camera's calibration")
    if cam is not None and (K.width, K.height) != (cam.width, cam.height):
        raise CalibrationFileError(f"calibration file {path!r}: field 'intrinsics' = {K.width} x {K.height} px: "
                                   f"the cell's side camera streams {cam.width} x {cam.height}")
    if cam is not None:
        for key, mine, cells, tol in (("fx", K.fx, cam.fx, FOCAL_TOLERANCE * cam.fx),
                                      ("fy", K.fy, cam.fy, FOCAL_TOLERANCE * cam.fy),
                                      ("cx", K.cx, cam.cx, CENTRE_TOLERANCE), ("cy", K.cy, cam.cy, CENTRE_TOLERANCE)):
            if not abs(mine - cells) <= tol:
                raise CalibrationFileError(
                    f"calibration file {path!r}: field 'intrinsics.{key}' = {mine} px is not the simulated side "
                    f"camera's {cells} px (tolerance {tol:.2f} px): the simulator renders with the cell file's "
                    f"intrinsics, so the heightmaps would be built with the wrong ones")
    return cal.camera_to_base


def _build_sim(cell: Cell, *, seed: int, objects: Sequence[str], n_objects: int, noise: bool = False,
               drag_coefficient: float = 0.0, calibration: str | None = None) -> CellIO:
    from tossingbot.cell.sim_io import SimCellIO

    return SimCellIO(cell, seed=seed, objects=objects, n_objects=n_objects, noise=noise,
                     drag_coefficient=drag_coefficient, side_pose=sim_side_pose(calibration, cell))


def _check_sim(cell_path: str | Path, calibration: str | None) -> None:
    """The simulator needs nothing beyond the cell file; a calibration file, when given, must have the simulated
    side camera's intrinsics (``sim_side_pose``)."""
    if calibration:
        from tossingbot.cell.config import load_cell

        sim_side_pose(calibration, load_cell(cell_path))


def _build_ur(cell: Cell, *, seed: int, objects: Sequence[str], n_objects: int, noise: bool = False,
              drag_coefficient: float = 0.0, calibration: str | None = None) -> CellIO:
    from calibration.calibration_file import CameraCalibration
    from tossingbot.cell.ur_io import URCellIO

    _check_ur(cell.path, calibration)
    return URCellIO(cell, CameraCalibration.load(calibration), objects=objects, n_objects=n_objects)


def _check_ur(cell_path: str | Path, calibration: str | None) -> None:
    """A UR cell needs the side camera's calibration file and a ``[driver.ur]`` section in the cell file."""
    from tossingbot.cell.ur_config import load_ur_config

    if not calibration:
        raise ValueError("driver 'ur' needs the side camera's calibration file: RunSettings.calibration "
                         "(--calibration FILE, written by `tossingbot calibrate`)")
    load_ur_config(cell_path)  # the cell file must say how to reach the cell (ConfigError names what's wrong)
    if not Path(calibration).is_file():
        raise ValueError(f"calibration file {calibration!r} (RunSettings.calibration) does not exist")


def _describe_ur(cell_path: str | Path) -> str:
    """The cell file's ``[driver.ur]`` section, validated, in one line."""
    from tossingbot.cell.ur_config import load_ur_config

    ur = load_ur_config(cell_path)
    cams = (f"RealSense side {ur.side_serial}, overhead {ur.overhead_serial} (calibration {ur.overhead_calibration}"
            f"{'' if ur.overhead_calibration.is_file() else ', NOT FOUND'})" if ur.cameras == "realsense"
            else f"the emulator's sim service on port {ur.sim_port}")
    return (f"[driver.ur]: controller {ur.host}, gripper {ur.gripper}, cameras: {cams}; settle {ur.settle_time} s, "
            f"stall after {ur.stall_periods} control periods")


CELL_IO_DRIVERS: dict[str, CellIODriver] = {
    "sim": CellIODriver(build=_build_sim, check=_check_sim, simulated=True),
    "ur": CellIODriver(build=_build_ur, check=_check_ur, simulated=False, describe=_describe_ur),
}
"""Driver name -> its cell IO (``--driver``)."""


def cell_io_driver(name: str) -> CellIODriver:
    """The driver called ``name``; ``ValueError`` naming the known drivers for another name."""
    try:
        return CELL_IO_DRIVERS[name]
    except (KeyError, TypeError):
        raise ValueError(f"driver {name!r} must be one of {', '.join(CELL_IO_DRIVERS)}") from None


def build_cell_io(name: str, cell: Cell, **options) -> CellIO:
    """The cell IO of driver ``name`` for ``cell``, connected; ``options`` as ``CellIODriver.build`` takes them."""
    return cell_io_driver(name).build(cell, **options)
