"""``tossingbot calibrate``: camera-to-robot calibration in the simulator (against ground truth) or on the real cell.

Simulator (``--driver sim``): the cell is built with the ChArUco board as a textured plate on the gripper
(``calibration.targets.BoardMount``: 20 mm beyond the TCP, facing along tool z); the procedure of
``calibration.procedure`` aims the board using the cell file's nominal camera pose, moves the simulated UR5
through the chosen poses (physics, collisions and protective stops on), renders and detects the board,
and solves with each method. The errors are against the simulator's true camera pose.

Real cell (``--driver ur``): the same procedure over ``drivers.ur.URRobot`` (ur_rtde) and
``drivers.ur.realsense.RealSenseCamera``. Mount the printed board (``--print-board FILE.pdf`` writes it at
true scale) on a flat plate as ``BoardMount`` describes, set the TCP on the controller to the fingertip
midpoint, give a rough camera pose (the cell file's ``[cameras.NAME]`` or ``--prior-position`` /
``--prior-look-at``), keep the e-stop at hand.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import tomllib

from tossingbot.cell.config import DEFAULT_CELL, Cell, ConfigError, load_cell
from tossingbot.cli.options import seed_int, write_json

if TYPE_CHECKING:  # the heavy imports (OpenCV, Pinocchio, PyBullet) wait until a calibration runs
    from calibration.procedure import CalibrationOutcome, CalibrationScene, Motion
    from calibration.targets import BoardMount, CharucoBoardSpec
    from drivers.pybullet.spec import PlateSpec

PLATE_THICKNESS = 0.004  # m
DEPTH_RANGES = {"side": (0.55, 1.1), "overhead": (0.7, 1.4)}  # m along the optical axis, per camera


def board_texture(spec: CharucoBoardSpec, pixels_per_square: int = 80) -> Path:
    """The board's image (RGB PNG) for the simulator's plate, written once per spec."""
    import cv2

    from calibration.targets import render_board

    key = hashlib.sha256(repr((spec, pixels_per_square)).encode()).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / "tossingbot-assets" / f"charuco_{key}.png"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        img = cv2.cvtColor(render_board(spec, pixels_per_square), cv2.COLOR_GRAY2BGR)
        tmp = path.with_suffix(".tmp.png")
        cv2.imwrite(str(tmp), img)
        tmp.replace(path)
    return path


def plate_spec(spec: CharucoBoardSpec, mount: BoardMount) -> PlateSpec:
    """The simulator's plate carrying ``spec`` as ``mount`` places it."""
    from drivers.pybullet.spec import PlateSpec

    c, _ = mount.plate_in_tcp(PLATE_THICKNESS)
    return PlateSpec(texture=str(board_texture(spec)), size=spec.plate_size, thickness=PLATE_THICKNESS,
                     xyz=tuple(float(v) for v in c), rpy=(0.0, 0.0, float(mount.yaw)))


def calibration_scene(cell: Cell, clearance: float = 0.05) -> CalibrationScene:
    """The floor (table top), the bin (walls and inside, up to the wall height) and the target boxes as keep-outs."""
    from calibration.procedure import CalibrationScene, KeepOut

    ws = cell.workspace
    z0 = cell.table_height
    wall_h = float(getattr(ws, "wall_height", 0.06))
    keep = [KeepOut((ws.x[0] - 0.02, ws.y[0] - 0.02, z0), (ws.x[1] + 0.02, ws.y[1] + 0.02, z0 + wall_h), "bin")]
    L, W, H = cell.boxes.size
    half = np.hypot(L / 2 + cell.boxes.wall, W / 2 + cell.boxes.wall)  # any yaw fits in this square
    for k, t in enumerate(cell.boxes.targets):
        keep.append(KeepOut((t[0] - half, t[1] - half, z0), (t[0] + half, t[1] + half, max(t[2], z0 + H)),
                            f"box {k}"))
    return CalibrationScene(floor_z=z0, keep_out=tuple(keep), clearance=clearance)


def nominal_camera_pose(cell: Cell, camera: str, position=None, look_at=None, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """A rough camera-to-base pose to aim the board: the given position/look-at, else the cell file's camera."""
    from drivers.pybullet.camera import camera_pose
    from drivers.pybullet.spec import CameraSpec

    if position is not None and look_at is not None:
        return camera_pose(CameraSpec(camera, tuple(position), tuple(look_at), tuple(up)))
    if camera not in cell.cameras:
        raise ConfigError(f"{cell.path}: no [cameras.{camera}] nominal pose; give --prior-position and "
                          f"--prior-look-at (m, base frame) for the {camera} camera")
    c = cell.cameras[camera]
    return camera_pose(CameraSpec(camera, tuple(c.position), tuple(c.look_at), tuple(c.up)))


def _sim_cell(cell: Cell, seed: int, noise: bool, spec: CharucoBoardSpec, mount: BoardMount):
    from drivers.pybullet.cell import SimCell
    from tossingbot.cell.sim_spec import sim_spec

    return SimCell(dataclasses.replace(sim_spec(cell, seed), plate=plate_spec(spec, mount)), noise=noise)


def _ur_devices(cell_path: Path, camera: str, host: str | None, serial: str | None):
    """URRobot and RealSenseCamera for the real cell (connection details: arguments, else the cell's [driver.ur])."""
    from drivers.ur.realsense import RealSenseCamera, RealSenseConfig
    from drivers.ur.robot import URRobot, URRobotConfig

    data = tomllib.loads(Path(cell_path).read_text()).get("driver", {}).get("ur", {})
    if data.get("cameras", "realsense") != "realsense":
        raise ConfigError(f"{cell_path}: [driver.ur] cameras = {data.get('cameras')!r}: calibrating needs the real "
                          f"RealSense cameras (the emulator's frames show no board; calibrate with --driver sim)")
    host = host or data.get("host")
    serial = serial or data.get(f"{camera}_serial")
    if not host:
        raise ConfigError(f"{cell_path}: no robot address: give --host or [driver.ur] host")
    return URRobot(URRobotConfig(host=host)), RealSenseCamera(RealSenseConfig(serial=serial))


@dataclass
class CalibrationDevices:
    """What a calibration drives: the robot, the camera, the camera's true pose (simulator; None on a real
    cell), how to close them, and how the arm moves between poses."""

    robot: object
    camera: object
    truth: np.ndarray | None
    close: Callable[[], None]
    motion: Motion


def _open_sim(cell, cell_path, camera, seed, noise, spec, mount, host, serial) -> CalibrationDevices:
    from calibration.procedure import Motion

    sim = _sim_cell(cell, seed, noise, spec, mount)
    if camera not in sim.cameras:
        sim.close()
        raise ConfigError(f"{cell_path}: the simulated cell has no {camera!r} camera (has {sorted(sim.cameras)})")
    cam = sim.cameras[camera]
    return CalibrationDevices(sim.robot, cam, cam.extrinsics, sim.close, Motion())


def _open_ur(cell, cell_path, camera, seed, noise, spec, mount, host, serial) -> CalibrationDevices:
    from calibration.procedure import Motion

    robot, cam = _ur_devices(cell_path, camera, host, serial)
    robot.connect()
    cam.connect()
    # a real arm moves at half the simulator's speed and settles longer (cables, mount flex, camera exposure)
    return CalibrationDevices(robot, cam, None, lambda: (cam.disconnect(), robot.disconnect()),
                              Motion(speed=0.5, acceleration=0.8, settle=1.0))


CALIBRATION_DEVICES: dict[str, Callable[..., CalibrationDevices]] = {"sim": _open_sim, "ur": _open_ur}


def _row(label: str, outcome: CalibrationOutcome, methods, fmt) -> str:
    cells = []
    for m in methods:
        r = outcome.results.get(m)
        cells.append(f"{fmt(r):>14s}" if r is not None else f"{'failed':>14s}")
    return f"  {label:26s}" + "".join(cells)


def report(outcome: CalibrationOutcome, meta: dict) -> dict:
    """The JSON figures: per method, errors vs truth (mm, deg), reprojection RMS (px), held-out residual."""
    out = dict(meta)
    out["views"] = len(outcome.views)
    out["views_with_board"] = outcome.used_views
    out["failures"] = outcome.failures
    out["methods"] = {}
    for m, r in outcome.results.items():
        out["methods"][m] = {
            "translation_error_mm": None if r.translation_error is None else 1000 * r.translation_error,
            "rotation_error_deg": None if r.rotation_error is None else float(np.rad2deg(r.rotation_error)),
            "reprojection_rms_px": r.reprojection_rms,
            "held_out": r.held_out if r.held_out_unit == "px" else 1000 * r.held_out,
            "held_out_unit": "px" if r.held_out_unit == "px" else "mm",
            "depth_scale": r.depth_scale,
            "camera_to_base": r.camera_to_base.tolist(),
            "residuals": r.residuals,
        }
    return out


def print_outcome(outcome: CalibrationOutcome, methods, header: str) -> None:
    print(header)
    print(f"  {'':26s}" + "".join(f"{m:>14s}" for m in methods))
    if any(r.translation_error is not None for r in outcome.results.values()):
        print(_row("translation error (mm)", outcome, methods, lambda r: f"{1000 * r.translation_error:.3f}"))
        print(_row("rotation error (deg)", outcome, methods, lambda r: f"{np.rad2deg(r.rotation_error):.4f}"))
    print(_row("reprojection RMS (px)", outcome, methods, lambda r: f"{r.reprojection_rms:.3f}"))
    print(_row("held-out residual", outcome, methods,
               lambda r: f"{r.held_out:.3f} px" if r.held_out_unit == "px" else f"{1000 * r.held_out:.3f} mm"))
    print(_row("depth scale", outcome, methods, lambda r: f"{r.depth_scale:.5f}"))
    for m, why in outcome.failures.items():
        print(f"  {m}: failed: {why}")


def run_calibrate(driver: str = "sim", cell_path: str | Path | None = None, camera: str = "side",
                  method: str = "both", noise: bool = False, poses: int = 20, seed: int = 0,
                  out: str | Path | None = None, host: str | None = None, serial: str | None = None,
                  prior_position=None, prior_look_at=None, quiet: bool = False) -> tuple[dict, CalibrationOutcome]:
    """Calibrate one camera; returns (the JSON report, the outcome). Writes the calibration file to ``out``:
    the ChArUco estimate when it was run and succeeded, else the depth method's."""
    from calibration.procedure import PoseSelection, calibrate
    from calibration.targets import BoardMount, CharucoBoardSpec
    from planning.kinematics import load_ur5
    from planning.tool import gripper_geometry
    from tossingbot.cell.config import DEFAULT_CELL

    cell_path = Path(cell_path or DEFAULT_CELL)
    cell = load_cell(cell_path)
    methods = ("charuco", "depth") if method == "both" else (method,)
    spec, mount = CharucoBoardSpec(), BoardMount()
    prior = nominal_camera_pose(cell, camera, prior_position, prior_look_at)
    arm = load_ur5(gripper_geometry(cell.gripper))
    selection = PoseSelection(n_poses=poses, seed=seed, depth_range=DEPTH_RANGES.get(camera, (0.55, 1.2)))
    t0 = time.perf_counter()
    try:
        open_devices = CALIBRATION_DEVICES[driver]
    except KeyError:
        raise ValueError(f"driver must be one of {', '.join(CALIBRATION_DEVICES)}, got {driver!r}") from None
    devices = open_devices(cell, cell_path, camera, seed, noise, spec, mount, host, serial)
    robot, cam, truth, closer, motion = devices.robot, devices.camera, devices.truth, devices.close, devices.motion

    def progress(i, n, view):
        if not quiet:
            ok = f"{len(view.detection)} corners" if view.detection is not None else "board not found"
            print(f"\r  pose {i + 1}/{n}: {ok}          ", end="", flush=True)

    try:
        outcome = calibrate(robot, cam, arm, spec, mount, calibration_scene(cell), prior, selection, motion,
                            methods, truth, camera, progress=progress)
    finally:
        if not quiet:
            print()
        closer()
    wall = time.perf_counter() - t0
    meta = {"command": "calibrate", "driver": driver, "camera": camera, "cell": str(cell_path), "noise": noise,
            "seed": seed, "poses": poses, "board": spec.label(), "wall_time_s": wall,
            "truth_camera_to_base": None if truth is None else truth.tolist()}
    rep = report(outcome, meta)
    if out:
        pick = "charuco" if "charuco" in outcome.results else next(iter(outcome.results))
        path = outcome.results[pick].calibration(camera, cam.intrinsics).save(out)
        rep["calibration_file"] = str(path)
        rep["calibration_method"] = pick
    if not quiet:
        print_outcome(outcome, methods, f"calibration of the {camera} camera ({driver}, noise "
                      f"{'on' if noise else 'off'}, seed {seed}): {outcome.used_views} of {len(outcome.views)} "
                      f"views with the board, {wall:.1f} s")
        if out:
            print(f"  wrote {rep['calibration_file']} ({rep['calibration_method']})")
    return rep, outcome


def write_board_file(path: str | Path) -> Path:
    """The default board for printing (``.pdf`` at exact size, or ``.png`` at 300 dpi)."""
    from calibration.targets import CharucoBoardSpec, write_board

    return write_board(CharucoBoardSpec(), path)


def cmd_calibrate(args: argparse.Namespace) -> int:
    from calibration.errors import CalibrationError

    if args.print_board:
        print(f"wrote {write_board_file(args.print_board)} (print at 100 % scale)")
        return 0
    try:
        rep, _ = run_calibrate(args.driver, args.cell, args.camera, args.method, args.noise, args.poses, args.seed,
                               args.out, args.host, args.serial, args.prior_position, args.prior_look_at)
    except CalibrationError as e:
        print(f"tossingbot calibrate: error: {e}", file=sys.stderr)
        return 2
    write_json(args.json, rep)
    return 0


def add_calibrate_command(sub) -> None:
    p = sub.add_parser(
        "calibrate", help="camera-to-robot calibration: ChArUco hand-eye and the paper's depth method",
        description="Moves the board on the gripper through automatically chosen poses, solves the camera's pose "
                    "with each method; in the simulator, prints the errors against the true camera pose.")
    p.add_argument("--driver", choices=tuple(CALIBRATION_DEVICES), default="sim",
                   help="sim: the simulated cell (errors against its true camera pose); ur: a real UR5 + RealSense")
    p.add_argument("--camera", default="side", help="which camera: side (default) or overhead")
    p.add_argument("--method", choices=("charuco", "depth", "both"), default="both")
    p.add_argument("--cell", default=str(DEFAULT_CELL), help="cell TOML (its camera pose is the nominal one)")
    p.add_argument("--noise", action="store_true", help="simulator: camera noise model on (D415-like depth noise)")
    p.add_argument("--poses", type=int, default=20, help="number of robot poses (default 20)")
    p.add_argument("--seed", type=seed_int, default=0, help="pose selection (and simulator) seed")
    p.add_argument("--out", metavar="CALIBRATION_FILE",
                   help="write the calibration JSON (the ChArUco estimate; the depth one with --method depth)")
    p.add_argument("--host", help="ur: the controller's address (default: the cell's [driver.ur] host)")
    p.add_argument("--serial", help="ur: the camera's serial (default: the cell's [driver.ur] <camera>_serial)")
    p.add_argument("--prior-position", dest="prior_position", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help="rough camera position (m, base frame) when the cell file has no [cameras.<camera>]")
    p.add_argument("--prior-look-at", dest="prior_look_at", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help="a point the camera looks at (m, base frame), with --prior-position")
    p.add_argument("--print-board", dest="print_board", metavar="FILE.pdf",
                   help="only write the board for printing (PDF at true scale, or PNG) and exit")
    p.add_argument("--json", metavar="PATH")
    p.set_defaults(func=cmd_calibrate)
