"""The real cell for the pick-and-throw loop (``--driver ur``): ``URCellIO`` implements
``tossingbot.cell.io.CellIO``, as ``tossingbot.cell.sim_io.SimCellIO`` does.

- ``robot``: ``drivers.ur.URRobot`` over ur_rtde (connects, uploads ur_rtde's control script).
- ``gripper``: from a factory keyed by ``[driver.ur] gripper`` (``UR_GRIPPER_BUILDERS``): an OnRobot RG2 on the
  tool IO (tool DO0 grips; tool DI0 is its grip-detected line, read through ur_rtde as digital input 16) or a
  Robotiq 2F-85 through its URCap socket. Its ``actuation_latency`` (the loop's release latency) is
  ``[driver.ur] gripper_latency`` when measured, else the driver's estimate.
- ``side`` / ``overhead``: RGB-D cameras from a provider factory keyed by ``[driver.ur] cameras``
  (``CAMERA_PROVIDERS``):
  ``realsense`` opens two USB D415s by serial; ``ursim`` reads the emulator's rendered frames through the same
  RealSense driver (``drivers.ur.emulated_realsense.EmulatedRealSense``). The side camera takes its pose and depth
  scale from the run's calibration file; the overhead one from ``overhead_calibration`` (on the emulator,
  without one, from the emulator's true pose: a rehearsal cell is calibrated exactly).
- ``now()``: the controller's clock (s); ``wait(s)``: wall time (the robot runs in real time);
  ``settle()``: a fixed ``settle_time`` wait.
- ``reset_if_empty()``: ``realsense``: the side heightmap shows an empty bin -> ask the operator to refill it
  (Enter at a terminal; without one, poll the camera until the bin is full again, up to ``refill_timeout``,
  then ``BinEmpty``); ``ursim``: the emulator's own bin reset.
- ``truth()``: no truth on a real cell (None); the emulator's simulator truth on ``ursim``.
- ``realtime``: True (trajectories stream at the controller's rate); ``frames_in_control_loop``: False (a camera
  read blocks); ``stall_periods``: ``[driver.ur] stall_periods``.

The loop (``tossingbot.loop.pick_and_throw``) never asks which provider it has.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from drivers.interface import CameraError, Gripper, RGBDCamera, RGBDFrame
from tossingbot.cell.config import Cell
from tossingbot.cell.io import CellRobot, Truth
from tossingbot.cell.ur_config import URDriverConfig, load_ur_config
from tossingbot.perception.heightmap import HeightmapSpec, heightmap_from_rgbd

EDGE_MARGIN = 0.03  # m of the workspace's edges (bin walls) left out of the empty-bin check
REFILL_POLL = 2.0  # s between looks at the bin while waiting for a refill without a terminal
HOME_SPEED, HOME_ACCELERATION = 0.5, 1.0  # rad/s, rad/s^2: the first move to the home pose


class BinEmpty(RuntimeError):
    """The bin is empty and nobody refilled it within the allowed time."""


class PoseCamera:
    """An ``RGBDCamera`` with a known pose ``camera_to_base`` (4x4, m) and depth scale
    (``z = depth_scale * z_measured``)."""

    def __init__(self, camera, pose: np.ndarray, depth_scale: float = 1.0) -> None:
        self.camera, self._pose = camera, np.asarray(pose, dtype=float).copy()
        self.depth_scale = float(depth_scale)

    @property
    def intrinsics(self):
        return self.camera.intrinsics

    @property
    def extrinsics(self) -> np.ndarray:
        return self._pose.copy()

    def read(self) -> RGBDFrame:
        f = self.camera.read()
        if self.depth_scale == 1.0:
            return f
        return replace(f, depth=(f.depth * np.float32(self.depth_scale)).astype(np.float32))

    def disconnect(self) -> None:
        self.camera.disconnect()


def calibrated_camera(camera, calibration) -> PoseCamera:
    """``camera`` with a ``calibration.calibration_file.CameraCalibration`` applied (its pose and depth scale);
    raises ``CameraError`` if the calibration is for another image size."""
    k, kc = camera.intrinsics, calibration.intrinsics
    if (k.width, k.height) != (kc.width, kc.height):
        raise CameraError(f"the calibration of camera {calibration.camera!r} is for {kc.width} x {kc.height} "
                          f"images, the camera streams {k.width} x {k.height}")
    return PoseCamera(camera, calibration.camera_to_base, calibration.depth_scale)


class OperatorRefill:
    """The bin reset on a real cell: an empty side heightmap -> an operator refills the bin.

    Empty: fewer than ``empty_pixels`` heightmap pixels (more than ``EDGE_MARGIN`` from the workspace's edges)
    stand more than ``empty_height`` m above the bin floor. ``interactive`` (default: stdin is a terminal) waits
    for Enter; otherwise the camera is polled every ``poll`` s until the bin is full again, and ``BinEmpty`` is
    raised after ``timeout`` s."""

    def __init__(self, camera, pose: np.ndarray, cell: Cell, empty_height: float, empty_pixels: int,
                 timeout: float, interactive: bool | None = None, poll: float = REFILL_POLL,
                 prompt: Callable[[str], str] = input, out=None) -> None:
        self.camera, self.pose = camera, np.asarray(pose, dtype=float)
        self.spec = HeightmapSpec.from_workspace(cell.workspace)
        self.empty_height, self.empty_pixels, self.timeout, self.poll = empty_height, empty_pixels, timeout, poll
        self.interactive = sys.stdin.isatty() if interactive is None else interactive
        self.prompt, self.out = prompt, out
        m = max(0, int(round(EDGE_MARGIN / cell.workspace.resolution)))
        rows, cols = cell.workspace.shape
        self.inner = (slice(m, rows - m), slice(m, cols - m))

    def occupied_pixels(self) -> int:
        """Heightmap pixels inside the bin standing above ``empty_height`` (m) now."""
        f = self.camera.read()
        _, height, _ = heightmap_from_rgbd(f.color, f.depth, self.camera.intrinsics, self.pose, self.spec)
        return int(np.count_nonzero(np.asarray(height)[self.inner] > self.empty_height))

    def __call__(self, force: bool = False) -> bool:
        """Refill an empty bin (True once refilled). ``force`` (the loop's reset after a run of failed grasps):
        ask the operator to spread the objects out; without a terminal nobody can, so it only warns (False)."""
        out = self.out or sys.stderr
        if force:
            print("\nmany grasps in a row failed: spread the objects in the bin out (or refill it)", file=out,
                  flush=True)
            if not self.interactive:
                return False
            self.prompt("press Enter when done ")
            return True
        n = self.occupied_pixels()
        if n >= self.empty_pixels:
            return False
        print(f"\nthe bin looks empty: {n} heightmap pixels above {self.empty_height * 100:.1f} cm (empty below "
              f"{self.empty_pixels}); refill it with objects and keep clear of the robot", file=out, flush=True)
        t_end = time.monotonic() + self.timeout
        while True:
            if self.interactive:
                self.prompt("press Enter when the bin is refilled ")
            else:
                time.sleep(self.poll)
            n = self.occupied_pixels()
            if n >= self.empty_pixels:
                print(f"bin refilled ({n} pixels occupied)", file=out, flush=True)
                return True
            if not self.interactive and time.monotonic() > t_end:
                raise BinEmpty(f"the bin is still empty ({n} heightmap pixels above {self.empty_height} m, fewer "
                               f"than empty_pixels = {self.empty_pixels}) after refill_timeout = {self.timeout} s "
                               f"([driver.ur] in the cell file); refill it and resume the run with --resume")
            if self.interactive:
                print(f"still empty ({n} pixels occupied)", file=out, flush=True)


@dataclass
class CellProviders:
    """What differs between a real cell and its emulator rehearsal: cameras, bin resets, truth."""

    side: object  # RGBDCamera with the calibrated pose as ``extrinsics``
    overhead: object  # RGBDCamera with a known pose
    reset_if_empty: Callable[..., bool]  # (force: bool = False) -> refilled
    note_grasp: Callable[[], None] = lambda: None
    grasp_object: Callable[[list], str | None] = lambda position: None
    has_truth: bool = False  # a simulator behind the cell (the emulator): truth and grasp_object answer from it
    truth: Callable[[], Truth | None] = lambda: None  # None: no simulator behind the cell
    closers: list[Callable[[], None]] = field(default_factory=list)  # in opening order; closed in reverse


def realsense_providers(cell: Cell, ur: URDriverConfig, side_calibration, objects, n_objects) -> CellProviders:
    """Two USB RealSense D415s; an operator refills the bin; no truth."""
    from calibration.calibration_file import CameraCalibration
    from drivers.ur.realsense import RealSenseCamera, RealSenseConfig

    overhead_cal = CameraCalibration.load(ur.overhead_calibration)
    closers: list = []
    try:
        side_rs = RealSenseCamera(RealSenseConfig(serial=ur.side_serial))
        side_rs.connect()
        closers.append(side_rs.disconnect)
        over_rs = RealSenseCamera(RealSenseConfig(serial=ur.overhead_serial))
        over_rs.connect()
        closers.append(over_rs.disconnect)
        side, overhead = calibrated_camera(side_rs, side_calibration), calibrated_camera(over_rs, overhead_cal)
    except BaseException:
        for c in reversed(closers):
            c()
        raise
    refill = OperatorRefill(side, side.extrinsics, cell, ur.empty_height, ur.empty_pixels, ur.refill_timeout)
    return CellProviders(side, overhead, refill, closers=closers)


def ursim_providers(cell: Cell, ur: URDriverConfig, side_calibration, objects, n_objects) -> CellProviders:
    """The emulator's cameras through the RealSense driver, its bin reset and its simulator truth."""
    from drivers.ur.emulated_realsense import EmulatedRealSense
    from drivers.ursim.sim_client import SimServiceClient

    client = SimServiceClient(ur.host, ur.sim_port)
    closers: list = [client.close]
    try:
        side_rs = EmulatedRealSense(client, "side").connect()
        closers.append(side_rs.disconnect)
        over_rs = EmulatedRealSense(client, "overhead").connect()
        closers.append(over_rs.disconnect)
        side = calibrated_camera(side_rs, side_calibration)
        if ur.overhead_calibration is not None:
            from calibration.calibration_file import CameraCalibration

            overhead = calibrated_camera(over_rs, CameraCalibration.load(ur.overhead_calibration))
        else:
            overhead = PoseCamera(over_rs, over_rs.true_pose)
    except BaseException:
        for c in reversed(closers):
            c()
        raise
    return CellProviders(side, overhead, lambda force=False: client.refill_if_empty(objects, n_objects, force),
                         note_grasp=client.note_grasp, grasp_object=client.grasp_object,
                         truth=lambda: Truth(**client.truth()), has_truth=True, closers=closers)


CAMERA_PROVIDERS: dict[str, Callable[..., CellProviders]] = {"realsense": realsense_providers,
                                                             "ursim": ursim_providers}
"""``[driver.ur] cameras`` -> the factory that opens the cell's cameras (and with them, its bin resets and truth);
its keys are ``tossingbot.cell.ur_config.CAMERA_SOURCES``."""


def build_cameras(cell: Cell, ur: URDriverConfig, side_calibration, objects, n_objects: int) -> CellProviders:
    """The cameras ``[driver.ur] cameras`` names, connected (their bin resets and truth with them).

    Raises ``ValueError`` naming the known camera sources for another name."""
    try:
        factory = CAMERA_PROVIDERS[ur.cameras]
    except KeyError:
        raise ValueError(f"[driver.ur] cameras = {ur.cameras!r} is not a camera source; known: "
                         f"{', '.join(CAMERA_PROVIDERS)}") from None
    return factory(cell, ur, side_calibration, list(objects), n_objects)


def rg2_gripper(ur: URDriverConfig, robot) -> tuple[Gripper, list[Callable[[], None]]]:
    """An OnRobot RG2 on the tool IO: tool DO0 grips, tool DI0 (ur_rtde's digital input 16) is its grip-detected
    line. Nothing to close: it lives on the robot's connection."""
    from drivers.ur.rg2 import RG2, RG2Config

    g = RG2(robot, RG2Config(mode="tool_io", actuation_latency=ur.gripper_latency),
            grip_detected=lambda: robot.getToolDigitalInState(0))
    return g, []


def robotiq_gripper(ur: URDriverConfig, robot) -> tuple[Gripper, list[Callable[[], None]]]:
    """A Robotiq 2F-85 through its URCap socket on the controller (``[driver.ur] host``), connected and activated."""
    from drivers.ur.robotiq import Robotiq2F85, Robotiq2F85Config

    g = Robotiq2F85(Robotiq2F85Config(host=ur.host, actuation_latency=ur.gripper_latency))
    g.connect()
    try:
        g.activate()
    except BaseException:
        g.disconnect()
        raise
    return g, [g.disconnect]


UR_GRIPPER_BUILDERS: dict[str, Callable[[URDriverConfig, object], tuple[Gripper, list[Callable[[], None]]]]] = {
    "rg2": rg2_gripper, "robotiq": robotiq_gripper}
"""``[driver.ur] gripper`` -> the factory of its UR driver, returning the gripper and what closes it; its keys
are ``tossingbot.cell.ur_config.UR_GRIPPER_DRIVERS``. The planner's geometry of the gripper (TCP offset, open
latency) is the cell file's ``[gripper] name`` in ``planning.tool.GRIPPER_GEOMETRIES``."""


def build_gripper(ur: URDriverConfig, robot) -> tuple[Gripper, list[Callable[[], None]]]:
    """The cell's gripper (``[driver.ur] gripper``), connected and open, and its closers (in opening order).

    Raises ``ValueError`` naming the known gripper drivers for another name."""
    try:
        factory = UR_GRIPPER_BUILDERS[ur.gripper]
    except KeyError:
        raise ValueError(f"[driver.ur] gripper = {ur.gripper!r} has no UR driver; known: "
                         f"{', '.join(UR_GRIPPER_BUILDERS)}") from None
    g, closers = factory(ur, robot)
    try:
        g.open(blocking=True)
    except BaseException:
        for c in reversed(closers):
            c()
        raise
    return g, closers


class URCellIO:
    """The UR cell (or its emulator) for ``tossingbot.loop.pick_and_throw.PickAndThrow``.

    Args:
        cell: the cell (``tossingbot.cell.config.Cell``); its file's ``[driver.ur]`` section says how to reach it.
        side_calibration: the side camera's ``CameraCalibration`` (pose and depth scale the heightmaps use).
        objects, n_objects: what an emulated bin reset drops (ignored on a real cell).
        ur: the ``[driver.ur]`` settings (default: read from ``cell.path``).
    """

    robot: CellRobot  # drivers.ur.URRobot
    gripper: Gripper  # UR_GRIPPER_BUILDERS[ur.gripper]
    side: RGBDCamera  # a PoseCamera: the calibrated pose as its extrinsics
    overhead: RGBDCamera
    side_pose: np.ndarray  # 4x4 camera-to-base (m): the side camera's calibrated pose

    # the controller runs in real time: a servo target every control period, checked for stalls
    realtime = True
    # a camera read blocks (a D415 frame every 33 ms; an emulator render ~0.1 s): never inside the servo loop
    frames_in_control_loop = False

    def __init__(self, cell: Cell, side_calibration, objects=("seen",), n_objects: int = 12,
                 ur: URDriverConfig | None = None) -> None:
        from drivers.ur.robot import URRobot, URRobotConfig

        self.cell, self.ur = cell, ur or load_ur_config(cell.path)
        self._closers: list[Callable[[], None]] = []
        self.robot = URRobot(URRobotConfig(host=self.ur.host)).connect()
        self._closers.append(self.robot.disconnect)
        try:
            self.gripper, gripper_closers = build_gripper(self.ur, self.robot)
            self._closers.extend(gripper_closers)
            self.providers = build_cameras(cell, self.ur, side_calibration, objects, n_objects)
            self._closers.extend(self.providers.closers)
            self.side, self.overhead = self.providers.side, self.providers.overhead
            self.side_pose = self.side.extrinsics  # the calibrated pose the heightmaps use
            self.robot.moveJ(np.asarray(cell.home, dtype=float).tolist(), HOME_SPEED, HOME_ACCELERATION)
        except BaseException:
            self.close()
            raise

    @property
    def has_truth(self) -> bool:
        """True with the emulator's cameras (its simulator's truth), False on a real cell."""
        return self.providers.has_truth

    @property
    def stall_periods(self) -> int:
        """``[driver.ur] stall_periods``: control periods a servo stream may fall behind before the arm stops."""
        return self.ur.stall_periods

    def now(self) -> float:
        """The controller's clock (s)."""
        return self.robot.getTimestamp()

    def wait(self, seconds: float) -> None:
        """Sleep ``seconds`` (s) of wall time: the robot runs in real time, holding its target."""
        time.sleep(seconds)

    def will_reset(self, force: bool = False) -> bool | None:
        """Not known without looking (``reset_if_empty`` asks the bin's providers): None, unless ``force``."""
        return True if force else None

    def reset_if_empty(self, force: bool = False, before: Callable[[], None] | None = None) -> bool:
        """The bin reset when it is empty (or, with ``force``, after a run of failed grasps); True if it was reset.
        ``before`` is called first (whether the bin is empty is known only by looking)."""
        if before is not None:
            before()
        return bool(self.providers.reset_if_empty(force=force))

    def note_grasp(self) -> None:
        """The emulator notes the held object for its truth; a real cell has nothing to note."""
        self.providers.note_grasp()

    def grasp_object(self, position) -> str | None:
        """The emulator's simulator truth about what a grasp at ``position`` (m) went for; None on a real cell."""
        return self.providers.grasp_object([float(v) for v in position])

    def note_aim(self) -> None:
        """Nothing to note: the grasp's place on its object is told by the in-process simulator only."""

    def grasp_aim(self, position, theta: float) -> None:
        """Not told through the emulator's sim service, nor by a real cell: None."""
        return None

    def settle(self) -> None:
        """Let a thrown object come to rest: ``[driver.ur] settle_time`` s (the arm holds)."""
        time.sleep(self.ur.settle_time)

    def at_rest(self, since: float, box_only: bool = False) -> bool:
        """Whether ``[driver.ur] settle_time`` s have passed on the controller's clock since ``since`` (s); a UR
        cannot tell more with ``box_only``."""
        return self.now() - since >= self.ur.settle_time

    def stop_reason(self) -> str | None:
        """None: the controller does not say through RTDE why it stopped (the teach pendant's log does)."""
        return None

    def truth(self) -> Truth | None:
        """The emulator's simulator truth about the last throw; None on a real cell."""
        return self.providers.truth()

    def close(self) -> None:
        """Disconnect everything (cameras first, the robot last); safe to call twice."""
        closers, self._closers = self._closers, []
        for c in reversed(closers):
            try:
                c()
            except Exception as e:  # keep closing the rest
                print(f"warning: closing the UR cell: {e}", file=sys.stderr)
