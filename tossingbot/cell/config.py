"""The cell configuration (``configs/*.toml``) as validated dataclasses.

Units: metres, radians, seconds; frame: the robot base frame (see ``planning``). ``load_cell`` raises
``ConfigError`` naming the file, the key, the value and what was expected; nothing is half-loaded. Any number of
boxes from 1 up. Whether the loaded cell can work (every box in reach with a speed margin, boxes apart, the
cameras seeing the openings and the workspace) is ``tossingbot.cell.validation.check_cell``'s to say.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomllib

from planning.limits import JointLimits, limits_profile
from planning.tool import gripper_geometry

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
DEFAULT_CELL = CONFIG_DIR / "sim.toml"


class ConfigError(ValueError):
    """A configuration file is missing, unreadable, or has a bad value."""


@dataclass(frozen=True, eq=False)
class Workspace:
    """The picking workspace: axis-aligned bounds in the base frame (m)."""

    x: tuple[float, float]
    y: tuple[float, float]
    z_bottom: float
    resolution: float
    wall_height: float = 0.06  # m: the bin's low walls stand on the bounds' edges, this high above z_bottom

    @property
    def shape(self) -> tuple[int, int]:
        """Heightmap (rows along y, columns along x) in pixels."""
        return (round((self.y[1] - self.y[0]) / self.resolution), round((self.x[1] - self.x[0]) / self.resolution))


@dataclass(frozen=True, eq=False)
class Release:
    """The paper's release constants: c_d (m), c_h (m), the joint-velocity reserve and gravity (m/s^2)."""

    c_d: float
    c_h: float
    velocity_margin: float
    gravity: float


@dataclass(frozen=True, eq=False)
class Boxes:
    """Target boxes: opening size (m), wall (m), target points p (n x 3, m) and yaws (n, rad)."""

    size: tuple[float, float, float]
    wall: float
    targets: np.ndarray
    yaw: np.ndarray


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole RGB-D camera: pose by position/look-at/up (m), intrinsics (px), clip planes (m)."""

    position: np.ndarray
    look_at: np.ndarray
    up: np.ndarray
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    near: float
    far: float


@dataclass(frozen=True, eq=False)
class Cell:
    """A whole cell: what `configs/sim.toml` holds."""

    name: str
    path: Path
    table_height: float
    workspace: Workspace
    release: Release
    limits: JointLimits
    dt: float
    gripper: str
    boxes: Boxes
    cameras: dict[str, Camera]
    home: np.ndarray  # rad
    grasp_seed: np.ndarray  # rad: the IK branch for grasps over the workspace is the one nearest this
    post_grasp_height: float  # m above the workspace bottom
    sim: dict = field(default_factory=dict)  # the optional [sim] keys given (SIM_KEYS); the simulator's defaults else


def _numbers(node) -> bool:
    """Whether ``node`` is a TOML number or a (nested) list of them: not a string, not a boolean."""
    if isinstance(node, list):
        return all(_numbers(x) for x in node)
    return isinstance(node, int | float) and not isinstance(node, bool)


# The keys of each table of a cell file ("cameras.*": each camera's; [sim] has SIM_KEYS; [driver.*]: the driver's own
# reader, tossingbot.cell.ur_config): another key is a misspelling, refused rather than left to its default.
CELL_KEYS: dict[str, tuple[str, ...]] = {
    "": ("name", "table_height", "workspace", "release", "boxes", "limits", "cameras", "gripper", "control", "robot",
         "sim", "driver"),
    "workspace": ("x", "y", "z_bottom", "resolution", "wall_height"),
    "release": ("c_d", "c_h", "velocity_margin", "gravity"),
    "boxes": ("targets", "yaw", "size", "wall"),
    "limits": ("profile",),
    "cameras.*": ("position", "look_at", "up", "width", "height", "fx", "fy", "cx", "cy", "near", "far"),
    "gripper": ("name",),
    "control": ("dt",),
    "robot": ("home", "grasp_seed", "post_grasp_height"),
}


def _check_keys(path: Path, data: dict) -> None:
    tables = [("", data)] + [(t, data.get(t)) for t in CELL_KEYS if t and t != "cameras.*"]
    tables += [(f"cameras.{n}", c) for n, c in (data.get("cameras") or {}).items()] \
        if isinstance(data.get("cameras"), dict) else []
    for name, table in tables:
        if table is None:
            continue
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: '{name}' = {table!r} must be a table")
        known = CELL_KEYS["cameras.*" if name.startswith("cameras.") else name]
        for key in table:
            if key not in known:
                where, table_name = (f"{name}.{key}", f"[{name}]") if name else (key, "the top level")
                raise ConfigError(f"{path}: unknown key '{where}'; known in {table_name}: {', '.join(known)}")


class _Reader:
    def __init__(self, path: Path, data: dict):
        self.path, self.data = path, data

    def get(self, dotted: str, kind: type, shape: tuple[int, ...] | None = None, positive: bool = False):
        node = self.data
        for part in dotted.split("."):
            if not isinstance(node, dict) or part not in node:
                raise ConfigError(f"{self.path}: missing key '{dotted}'")
            node = node[part]
        where = f"{self.path}: '{dotted}' = {node!r}"
        if kind is str:
            if not isinstance(node, str):
                raise ConfigError(f"{where} must be a string")
            return node
        if kind is int:
            if not isinstance(node, int) or isinstance(node, bool) or node <= 0:
                raise ConfigError(f"{where} must be a positive integer")
            return node
        if not _numbers(node):  # np.asarray would read "0.7" as 0.7 and true as 1.0
            raise ConfigError(f"{where} must be numeric (a number, or a list of numbers), not quoted or a boolean")
        try:
            arr = np.asarray(node, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"{where} must be numeric") from None
        if shape is not None and (arr.ndim != len(shape)
                                  or any(s not in (-1, a) for s, a in zip(shape, arr.shape, strict=True))):
            raise ConfigError(f"{where} must have shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ConfigError(f"{where} must be finite")
        if positive and np.any(arr <= 0):
            raise ConfigError(f"{where} must be > 0")
        return float(arr) if shape is None else arr


# Optional [sim] keys: simulator settings, passed as they are to drivers.pybullet.spec.SimCellSpec (documented there;
# finger_spinning_friction to its GripperSpec's spinning_friction).
SIM_KEYS = {
    "finger_spinning_friction": "m: a finger pad's torsional friction per newton of grip (>= 0; 0 before 2026-12-24)",
    "substeps": "physics steps per control period (integer >= 1)",
    "object_sleeping": "true: resting objects may fall asleep (boolean)",
    "sleep_threshold": "(m/s)^2 + (rad/s)^2 below which an object counts as at rest (> 0)",
}


def _sim_settings(path: Path, data: dict) -> dict:
    table = data.get("sim", {})
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: 'sim' = {table!r} must be a table")
    out: dict = {}
    for key, value in table.items():
        where = f"{path}: 'sim.{key}' = {value!r}"
        if key not in SIM_KEYS:
            raise ConfigError(f"{path}: unknown key 'sim.{key}'; known: {', '.join(SIM_KEYS)}")
        if key == "object_sleeping" and not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false")
        if key == "substeps" and (not isinstance(value, int) or isinstance(value, bool) or value < 1):
            raise ConfigError(f"{where} must be an integer >= 1")
        number = not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(value)
        if key == "sleep_threshold" and not (number and value > 0):
            raise ConfigError(f"{where} must be a number > 0")
        if key == "finger_spinning_friction" and not (number and value >= 0):
            raise ConfigError(f"{where} must be a number of metres >= 0")
        out[key] = float(value) if key in ("sleep_threshold", "finger_spinning_friction") else value
    return out


MIN_HEIGHTMAP_PIXELS = 32  # px along each side of the workspace's heightmap: a smaller one is a typo in the resolution
MIN_LOOK_DISTANCE = 1e-3  # m: a camera's look-at point at least this far from its position (a viewing direction)


def _check_camera_axes(path: Path, key: str, cam: Camera) -> None:
    """A camera's position, look-at and up must define a frame: look-at away from the position, up a direction
    not along the view."""
    view = cam.look_at - cam.position
    dist = float(np.linalg.norm(view))
    if dist < MIN_LOOK_DISTANCE:
        raise ConfigError(f"{path}: '{key}.look_at' = {cam.look_at.tolist()} is {dist:.4f} m from '{key}.position' = "
                          f"{cam.position.tolist()}: it must be at least {MIN_LOOK_DISTANCE} m away (it sets the "
                          f"viewing direction)")
    up = float(np.linalg.norm(cam.up))
    if up < 1e-9:
        raise ConfigError(f"{path}: '{key}.up' = {cam.up.tolist()} must be a non-zero direction")
    sin = float(np.linalg.norm(np.cross(view / dist, cam.up / up)))
    if sin < 1e-3:
        raise ConfigError(f"{path}: '{key}.up' = {cam.up.tolist()} is parallel to the viewing direction "
                          f"{(view / dist).round(4).tolist()} (from position to look_at): it must point away from "
                          f"it (the image's up)")


def load_cell(path: str | Path = DEFAULT_CELL) -> Cell:
    """Read and validate a cell TOML file."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"cell file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"cell file {path} cannot be read: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"cell file {path} is not valid TOML: {e}") from None
    _check_keys(path, data)
    r = _Reader(path, data)

    x, y = r.get("workspace.x", float, (2,)), r.get("workspace.y", float, (2,))
    if x[0] >= x[1] or y[0] >= y[1]:
        raise ConfigError(f"{path}: workspace bounds x = {x.tolist()}, y = {y.tolist()} must be increasing")
    wall_height = r.get("workspace.wall_height", float) if "wall_height" in data.get("workspace", {}) else 0.06
    if wall_height < 0:
        raise ConfigError(f"{path}: 'workspace.wall_height' = {wall_height} must be >= 0 m (0: no walls)")
    ws = Workspace((float(x[0]), float(x[1])), (float(y[0]), float(y[1])), r.get("workspace.z_bottom", float),
                   r.get("workspace.resolution", float, positive=True), wall_height)

    if min(ws.shape) < MIN_HEIGHTMAP_PIXELS:
        rows, cols = ws.shape
        raise ConfigError(f"{path}: 'workspace.resolution' = {ws.resolution} m makes a {rows} x {cols} px "
                          f"heightmap of the workspace ({y[1] - y[0]:.3f} x {x[1] - x[0]:.3f} m); it needs at least "
                          f"{MIN_HEIGHTMAP_PIXELS} px along each side (the shipped cells: 5 mm, 140 x 180 px)")
    rel = Release(r.get("release.c_d", float, positive=True), r.get("release.c_h", float),
                  r.get("release.velocity_margin", float), r.get("release.gravity", float, positive=True))
    if not 0 <= rel.velocity_margin < 1:
        raise ConfigError(f"{path}: 'release.velocity_margin' = {rel.velocity_margin} must be in [0, 1)")

    if (data.get("boxes") or {}).get("targets") == []:
        raise ConfigError(f"{path}: 'boxes.targets' = [] must list at least one box (any number from 1 up)")
    targets = r.get("boxes.targets", float, (-1, 3))
    yaw = r.get("boxes.yaw", float, (-1,))
    if len(targets) == 0 or len(yaw) != len(targets):
        raise ConfigError(f"{path}: 'boxes.targets' ({len(targets)}) and 'boxes.yaw' ({len(yaw)}) must be "
                          f"non-empty and of equal length")
    rho = np.hypot(targets[:, 0], targets[:, 1])
    if np.any(rho <= rel.c_d):
        k = int(np.argmin(rho))
        raise ConfigError(f"{path}: box {k} at {targets[k].tolist()} is {rho[k]:.3f} m from the base axis, "
                          f"inside the release circle c_d = {rel.c_d} m")
    size = r.get("boxes.size", float, (3,), positive=True)
    boxes = Boxes((float(size[0]), float(size[1]), float(size[2])), r.get("boxes.wall", float, positive=True),
                  targets, yaw)

    try:
        limits = limits_profile(r.get("limits.profile", str))
    except ValueError as e:
        raise ConfigError(f"{path}: 'limits.profile': {e}") from None

    cams = {}
    for name in (data.get("cameras") or {}):
        k = f"cameras.{name}"
        cams[name] = Camera(r.get(f"{k}.position", float, (3,)), r.get(f"{k}.look_at", float, (3,)),
                            r.get(f"{k}.up", float, (3,)), r.get(f"{k}.width", int), r.get(f"{k}.height", int),
                            r.get(f"{k}.fx", float, positive=True), r.get(f"{k}.fy", float, positive=True),
                            r.get(f"{k}.cx", float), r.get(f"{k}.cy", float),
                            r.get(f"{k}.near", float, positive=True), r.get(f"{k}.far", float, positive=True))
        if cams[name].near >= cams[name].far:
            raise ConfigError(f"{path}: '{k}.near' must be below '{k}.far'")
        _check_camera_axes(path, k, cams[name])

    gripper = r.get("gripper.name", str)
    try:
        gripper_geometry(gripper)
    except ValueError as e:
        raise ConfigError(f"{path}: 'gripper.name': {e}") from None
    dt = r.get("control.dt", float, positive=True)
    if not math.isclose(1.0 / dt, round(1.0 / dt), rel_tol=1e-9):
        raise ConfigError(f"{path}: 'control.dt' = {dt} s must be the period of a whole-Hz control rate")
    home = r.get("robot.home", float, (6,))
    grasp_seed = r.get("robot.grasp_seed", float, (6,))
    for key, q in (("robot.home", home), ("robot.grasp_seed", grasp_seed)):
        bad = (q < limits.position_min) | (q > limits.position_max)
        if np.any(bad):
            j = int(np.argmax(bad))
            raise ConfigError(f"{path}: '{key}'[{j}] = {q[j]} rad is outside joint {j}'s range "
                              f"[{limits.position_min[j]:.4f}, {limits.position_max[j]:.4f}] rad of '{limits.name}'")
    return Cell(home=home, grasp_seed=grasp_seed,
                post_grasp_height=r.get("robot.post_grasp_height", float, positive=True),
                name=r.get("name", str), path=path, table_height=r.get("table_height", float), workspace=ws,
                release=rel, limits=limits, dt=dt, gripper=gripper, boxes=boxes, cameras=cams,
                sim=_sim_settings(path, data))


def box_opening_corners(boxes: Boxes, k: int) -> np.ndarray:
    """The 4 corners (4 x 2, m) of box ``k``'s opening in the xy plane."""
    c, s = np.cos(boxes.yaw[k]), np.sin(boxes.yaw[k])
    hl, hw = boxes.size[0] / 2, boxes.size[1] / 2
    local = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
    return boxes.targets[k, :2] + local @ np.array([[c, s], [-s, c]])
