"""Plain data describing a simulated cell. ``tossingbot.cell.sim_spec`` fills it from a cell TOML file.

Units: metres, radians, seconds, kilograms, newtons. Frame: the robot base frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planning.tool import GripperGeometry

RELEASE_OPENING = 0.005  # m the fingertips must separate (both fingers together) before a held object is free


SLEEP_THRESHOLD = 1e-3  # (m/s)^2 + (rad/s)^2: at rest = below ~3 cm/s and ~0.03 rad/s (Bullet's own 0.05 lets an
# object creep at 0.2 m/s for 2 s and then freeze; resting objects here jitter at ~1e-4 m/s and sleep under both)


def _finite(name: str, values) -> None:
    a = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")


#: m: each finger pad's torsional ("spinning") friction, Bullet's torque limit about the contact normal per newton of
#: normal force. Bullet's point contacts have none of their own, so a pad without it lets a held object turn
#: freely about the closing axis: a hammer held 4 cm from its centre of mass swung 64 degrees in the fingers during
#: the throw, and 7 cm from it left them before the release (2026-12-24, ``docs/RESULTS.md``). A soft pad's contact
#: patch resists that turn: a patch of radius a at friction coefficient mu holds about (2/3) mu a per newton, and
#: 0.003 m is a 4.5 mm patch at the pads' mu = 1 (a 2 cm handle pressed into rubber at 40 N makes a strip about 2 cm
#: by 5 mm). Runs before 2026-12-24 had 0 on the pads (1e-4 m in all, the objects' own: the cell file's ``[sim]
#: finger_spinning_friction = 0``).
FINGER_SPINNING_FRICTION = 0.003


@dataclass(frozen=True)
class GripperSpec:
    """The parallel-jaw gripper built on tool0. ``from_geometry`` takes its dimensions and open latency from a
    ``planning.tool.GripperGeometry`` (the one source the planners read too); masses, force, finger speed and
    friction are the simulator's own."""

    tcp_offset: float = 0.195  # m, tool0 z to the fingertip midpoint
    body_length: float = 0.140  # m, flange to finger knuckles
    finger_length: float = 0.055  # m
    max_opening: float = 0.110  # m between the fingertips
    body_mass: float = 0.78  # kg (RG2)
    finger_mass: float = 0.05  # kg each
    force: float = 40.0  # N per finger (RG2: 3-40 N)
    finger_speed: float = 0.25  # m/s per finger
    command_delay: float = 0.055  # s from a command to the fingers starting to move (tool IO + controller)
    friction: float = 1.0  # lateral friction of the finger pads
    spinning_friction: float = FINGER_SPINNING_FRICTION  # m: the pads' torsional friction (torque limit / normal force)

    def __post_init__(self) -> None:
        _finite("GripperSpec", [getattr(self, f) for f in self.__dataclass_fields__])
        if abs(self.body_length + self.finger_length - self.tcp_offset) > 1e-9:
            raise ValueError("GripperSpec: body_length + finger_length must equal tcp_offset")
        if self.spinning_friction < 0:
            raise ValueError(f"GripperSpec: spinning_friction = {self.spinning_friction} m must be >= 0")
        if self.finger_speed <= 0 or self.command_delay < 0:
            raise ValueError(f"GripperSpec: finger_speed = {self.finger_speed} m/s must be > 0 and command_delay = "
                             f"{self.command_delay} s >= 0")

    @property
    def open_latency(self) -> float:
        """Time from an open command until the fingertips are ``RELEASE_OPENING`` further apart (s): the command
        delay, then each finger moving half of it at ``finger_speed``."""
        return self.command_delay + RELEASE_OPENING / 2 / self.finger_speed

    @classmethod
    def from_geometry(cls, g: GripperGeometry, **actuation) -> GripperSpec:
        """The simulated gripper of ``g``: its dimensions, and the command delay that makes ``open_latency``
        equal ``g.open_latency``. ``actuation``: other fields (masses, force, finger_speed, friction,
        spinning_friction).
        ``ValueError`` when ``g.open_latency`` is shorter than the fingers take to open ``RELEASE_OPENING``."""
        speed = actuation.get("finger_speed", cls.finger_speed)
        opening = RELEASE_OPENING / 2 / speed
        if g.open_latency < opening:
            raise ValueError(f"GripperGeometry {g.name!r}: open_latency = {g.open_latency} s is below the {opening} s "
                             f"the simulated fingers take to open {RELEASE_OPENING * 1e3:.0f} mm at {speed} m/s each")
        return cls(tcp_offset=g.tcp_offset, body_length=g.body_length, finger_length=g.finger_length,
                   max_opening=g.max_opening, command_delay=g.open_latency - opening, **actuation)


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole RGB-D camera looking from ``position`` at ``look_at`` with ``up`` (m); intrinsics in px."""

    name: str
    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float]
    width: int = 640
    height: int = 480
    fx: float = 616.0
    fy: float = 616.0
    cx: float = 320.0
    cy: float = 240.0
    near: float = 0.1
    far: float = 3.0
    depth_noise: float = 0.0  # m: std of depth noise at 1 m (grows with z^2, D415-like ~0.001-0.002)
    pixel_noise: float = 0.0  # std of colour noise (0-255 scale)

    def __post_init__(self) -> None:
        _finite(f"CameraSpec {self.name}", [*self.position, *self.look_at, *self.up, self.fx, self.fy, self.cx,
                                             self.cy, self.near, self.far, self.depth_noise, self.pixel_noise])
        if not 0 < self.near < self.far:
            raise ValueError(f"CameraSpec {self.name}: need 0 < near ({self.near}) < far ({self.far})")


@dataclass(frozen=True)
class BoxSpec:
    """A bottomless target box standing on the table: opening centre (x, y) and yaw; size (m)."""

    x: float
    y: float
    yaw: float
    length: float = 0.25
    width: float = 0.15
    height: float = 0.20
    wall: float = 0.01


@dataclass(frozen=True)
class PlateSpec:
    """A flat textured plate fixed to the TCP (a calibration target on a bracket beyond the fingertips).

    Plate frame: its middle; z = the normal of the textured face (at z = +thickness / 2); the texture
    spans that face with image right = +x and image up = +y. ``xyz`` (m) and ``rpy`` (rad, fixed-axis
    roll-pitch-yaw as in URDF) place the plate frame in the TCP frame.
    """

    texture: str  # path of an image file (PNG) for the face
    size: tuple[float, float]  # m, face extent along plate x and y
    thickness: float = 0.004  # m
    mass: float = 0.15  # kg (aluminium composite)
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.018)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _finite("PlateSpec", [*self.size, self.thickness, self.mass, *self.xyz, *self.rpy])
        if len(self.size) != 2 or min(self.size) <= 0 or self.thickness <= 0 or self.mass <= 0:
            raise ValueError(f"PlateSpec: size (2 values), thickness and mass must be > 0, got {self}")


@dataclass(frozen=True)
class SimCellSpec:
    """Everything the simulator needs to build the cell.

    Attributes:
        table_height: z of the table top (m).
        workspace_x, workspace_y: bounds of the picking workspace (m).
        bin_wall_height: height of the low walls around the workspace (m); 0 for none.
        boxes: the target boxes.
        cameras: the RGB-D cameras.
        gripper: the gripper geometry and actuation.
        dt: control period (s); physics runs ``substeps`` steps per period.
        substeps: physics steps per control period (an integer >= 1); the physics time step is
            ``dt / substeps`` s. Default 2 (1 kHz physics under the 500 Hz controller: the motor gains of
            ``robot.POSITION_GAIN`` are tuned for it); 1 runs physics at the control rate.
        solver_iterations: the contact solver's iteration cap per physics step.
        joint_position_min/max, joint_velocity_max (rad, rad/s): the controller's limits; a command
            beyond them triggers a protective stop.
        joint_torque_max (N m): the motors' torque limits (UR5: 150, 150, 150, 28, 28, 28).
        home (rad): the initial joint configuration.
        collision_force (N): contact normal force between the arm and the static scene that trips a
            protective stop.
        servo_timeout (s): servoJ holds a target at most this long past its ``time`` before the
            controller stops the arm (a stalled stream).
        seed: the cell's random seed (object drops, colours, noise).
        plate: an optional calibration plate fixed to the TCP (link ``calibration_plate``).
        object_sleeping: let objects fall asleep (PyBullet ``ACTIVATION_STATE_ENABLE_SLEEPING``): an object
            whose squared speed ``|v|^2 + |w|^2`` ((m/s)^2 + (rad/s)^2) stays below ``sleep_threshold`` for
            Bullet's fixed 2 s is no longer simulated until a contact with a moving body (the fingers, a
            thrown object) or ``SimCell.wake_objects`` wakes it. Its pose is frozen meanwhile, so it costs no
            contact-solver time. False (the default) = every object is simulated every step.
        sleep_threshold: the squared-speed bound above ((m/s)^2 + (rad/s)^2, > 0); used only with
            ``object_sleeping``. Default 1e-3 (about 3 cm/s or 0.03 rad/s); Bullet's own is 0.05.
    """

    table_height: float = -0.20
    workspace_x: tuple[float, float] = (-0.45, 0.45)
    workspace_y: tuple[float, float] = (-0.85, -0.15)
    bin_wall_height: float = 0.06
    boxes: tuple[BoxSpec, ...] = ()
    cameras: tuple[CameraSpec, ...] = ()
    gripper: GripperSpec = field(default_factory=GripperSpec)
    dt: float = 0.002
    substeps: int = 2
    solver_iterations: int = 150
    joint_position_min: tuple[float, ...] = (-2 * np.pi, -2 * np.pi, -np.pi, -2 * np.pi, -2 * np.pi, -2 * np.pi)
    joint_position_max: tuple[float, ...] = (2 * np.pi, 2 * np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi)
    joint_velocity_max: tuple[float, ...] = (np.pi,) * 6
    joint_torque_max: tuple[float, ...] = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
    home: tuple[float, ...] = (np.pi / 2, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0)
    collision_force: float = 50.0
    servo_timeout: float = 0.02
    gravity: float = 9.81
    seed: int = 0
    plate: PlateSpec | None = None
    object_sleeping: bool = False
    sleep_threshold: float = SLEEP_THRESHOLD

    def __post_init__(self) -> None:
        _finite("SimCellSpec", [self.table_height, *self.workspace_x, *self.workspace_y, self.bin_wall_height,
                                self.dt, *self.joint_position_min, *self.joint_position_max,
                                *self.joint_velocity_max, *self.joint_torque_max, *self.home,
                                self.collision_force, self.servo_timeout, self.gravity, self.sleep_threshold])
        if not isinstance(self.substeps, int) or isinstance(self.substeps, bool):
            raise ValueError(f"SimCellSpec: substeps must be an integer, got {self.substeps!r}")
        if self.dt <= 0 or self.substeps < 1:
            raise ValueError(f"SimCellSpec: dt ({self.dt}) must be > 0 and substeps ({self.substeps}) >= 1")
        if not isinstance(self.object_sleeping, bool):
            raise ValueError(f"SimCellSpec: object_sleeping must be True or False, got {self.object_sleeping!r}")
        if self.sleep_threshold <= 0:
            raise ValueError(f"SimCellSpec: sleep_threshold ({self.sleep_threshold} (m/s)^2 + (rad/s)^2) must be > 0")
        for name in ("joint_position_min", "joint_position_max", "joint_velocity_max", "joint_torque_max", "home"):
            if len(getattr(self, name)) != 6:
                raise ValueError(f"SimCellSpec.{name} must have 6 entries")
