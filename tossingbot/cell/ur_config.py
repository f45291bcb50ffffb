"""The ``[driver.ur]`` section of a cell file: how ``--driver ur`` reaches the cell (``tossingbot.cell.ur_io``).

    [driver.ur]
    host = "192.168.1.10"              # the UR controller (ur_rtde: RTDE 30004, dashboard 29999)
    gripper = "rg2"                    # rg2: OnRobot RG2 on the tool IO | robotiq: 2F-85 through its URCap socket
    cameras = "realsense"              # realsense: USB D415s by serial | ursim: the emulator's sim service
    side_serial = "012345678901"       # cameras = "realsense": the side (heightmap) camera
    overhead_serial = "012345678902"   # cameras = "realsense": the overhead (landing) camera
    overhead_calibration = "calibration/overhead.json"   # its CameraCalibration file (relative to the cell file)
    sim_port = 30020                   # cameras = "ursim": the sim-service port of ``python -m drivers.ursim``
    settle_time = 1.0                  # s waited after a throw before the overhead image
    gripper_latency = 0.06             # s, measured open latency (optional; default: the driver's estimate)
    empty_height = 0.01                # m: the bin is empty when fewer than ``empty_pixels`` heightmap pixels
    empty_pixels = 40                  #    (inside the workspace, 3 cm from its edges) stand higher than this
    refill_timeout = 600.0             # s an operator has to refill an empty bin before the run stops
    stall_periods = 5                  # a servo stream stops the arm after a gap of this many control periods

The side camera's calibration is the run's ``--calibration FILE`` (``calibration.calibration_file``).
``load_ur_config`` raises ``tossingbot.cell.config.ConfigError`` naming the file, the key, the value and the limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import tomllib

from tossingbot.cell.config import ConfigError

# the names the keyed factories of tossingbot.cell.ur_io take (UR_GRIPPER_BUILDERS, CAMERA_PROVIDERS), checked
# here so that a bad name is a ConfigError when the file loads, before anything connects
UR_GRIPPER_DRIVERS = ("rg2", "robotiq")  # [driver.ur] gripper: the UR gripper drivers (not the planner's geometry)
CAMERA_SOURCES = ("realsense", "ursim")  # [driver.ur] cameras


def _number(name: str, v, lo: float, hi: float, unit: str) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        raise ValueError(f"'{name}' = {v!r} must be a number in [{lo}, {hi}] {unit}".rstrip())


@dataclass(frozen=True)
class URDriverConfig:
    """How the loop reaches a UR cell. Lengths in m, times in s; see the module docstring for each key."""

    host: str
    gripper: str = "rg2"
    cameras: str = "realsense"
    side_serial: str | None = None
    overhead_serial: str | None = None
    overhead_calibration: Path | None = None
    sim_port: int = 30020
    settle_time: float = 1.0
    gripper_latency: float | None = None
    empty_height: float = 0.01
    empty_pixels: int = 40
    refill_timeout: float = 600.0
    stall_periods: int = 5

    def __post_init__(self) -> None:
        if not isinstance(self.host, str) or not self.host.strip():
            raise ValueError(f"'host' = {self.host!r} must be the UR controller's address")
        if self.gripper not in UR_GRIPPER_DRIVERS:
            raise ValueError(f"'gripper' = {self.gripper!r} must be one of {', '.join(UR_GRIPPER_DRIVERS)}")
        if self.cameras not in CAMERA_SOURCES:
            raise ValueError(f"'cameras' = {self.cameras!r} must be one of {', '.join(CAMERA_SOURCES)}")
        for name in ("side_serial", "overhead_serial"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, str) or not v.strip()):
                raise ValueError(f"'{name}' = {v!r} must be a camera serial number (a non-empty string)")
        if self.cameras == "realsense":
            needed = ("side_serial", "overhead_serial", "overhead_calibration")
            missing = [n for n in needed if getattr(self, n) is None]
            if missing:
                raise ValueError(f"cameras = 'realsense' needs {', '.join(repr(m) for m in missing)} "
                                 f"(the two D415s by serial, and the overhead camera's calibration file)")
            if self.side_serial == self.overhead_serial:
                raise ValueError(f"'side_serial' and 'overhead_serial' are both {self.side_serial!r}: two cameras")
        if isinstance(self.sim_port, bool) or not isinstance(self.sim_port, int) or not 0 < self.sim_port < 65536:
            raise ValueError(f"'sim_port' = {self.sim_port!r} must be a TCP port in 1..65535")
        _number("settle_time", self.settle_time, 0.0, 10.0, "s")
        if self.gripper_latency is not None:
            _number("gripper_latency", self.gripper_latency, 0.0, 1.0, "s")
        _number("empty_height", self.empty_height, 1e-3, 0.2, "m")
        if isinstance(self.empty_pixels, bool) or not isinstance(self.empty_pixels, int) or self.empty_pixels < 1:
            raise ValueError(f"'empty_pixels' = {self.empty_pixels!r} must be a positive integer")
        _number("refill_timeout", self.refill_timeout, 1.0, 86400.0, "s")
        if isinstance(self.stall_periods, bool) or not isinstance(self.stall_periods, int) or not (
                2 <= self.stall_periods <= 500):
            raise ValueError(f"'stall_periods' = {self.stall_periods!r} must be an integer in [2, 500] control periods")


def load_ur_config(path: str | Path) -> URDriverConfig:
    """The ``[driver.ur]`` section of cell file ``path``, validated (``ConfigError`` names what is wrong)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"cell file {path} does not exist") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"cell file {path} cannot be read: {e}") from None
    section = (data.get("driver") or {}).get("ur")
    if not isinstance(section, dict):
        raise ConfigError(f"{path}: no [driver.ur] section; --driver ur needs at least 'host' (the UR controller's "
                          f"address); see configs/ur5.toml")
    known = {f.name for f in fields(URDriverConfig)}
    unknown = sorted(set(section) - known)
    if unknown:
        raise ConfigError(f"{path}: unknown key 'driver.ur.{unknown[0]}' (known: {', '.join(sorted(known))})")
    if "host" not in section:
        raise ConfigError(f"{path}: missing key 'driver.ur.host' (the UR controller's address)")
    values = dict(section)
    cal = values.get("overhead_calibration")
    if cal is not None:
        if not isinstance(cal, str) or not cal:
            raise ConfigError(f"{path}: 'driver.ur.overhead_calibration' = {cal!r} must be a file path")
        p = Path(cal).expanduser()
        values["overhead_calibration"] = p if p.is_absolute() else (path.parent / p)
    try:
        return URDriverConfig(**values)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{path}: [driver.ur] {e}") from None
