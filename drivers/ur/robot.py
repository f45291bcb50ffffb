"""A UR robot over ur_rtde (``RTDEControlInterface``, ``RTDEReceiveInterface``, ``RTDEIOInterface``,
``DashboardClient``), with ur_rtde's method names and units and typed exceptions instead of False returns.

Every command is checked before anything is sent (``CommandRejected``: NaN/inf, wrong length, lookahead
outside [0.03, 0.2] s, gain outside [100, 2000], joint speed beyond ``max_joint_speed`` (3.14 rad/s),
joint acceleration beyond ``max_joint_acceleration`` (40 rad/s^2), ...). When ur_rtde reports failure the
cause is looked up: ``ProtectiveStop`` (the receive interface reports a protective stop), ``EmergencyStop``,
``NotConnected`` (not connected, or the control script is not running). Stop commands (stopJ, stopL,
servoStop, speedStop) do nothing when the arm is at rest anyway (a protective stop, no program running),
so a fault handler can always call them.

After a protective stop, ``recover()`` does what an operator does: wait until 5 s after the stop, unlock it
(dashboard), close the safety popup, re-upload the control script and wait for it to run.

Units: rad, rad/s, rad/s^2; m, m/s, m/s^2; s. Poses [x, y, z, rx, ry, rz] (axis-angle) in the base frame.
ur_rtde is imported in ``connect()``, so importing this module needs no vendor SDK.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

from drivers.interface import (
    PROTECTIVE_STOP_UNLOCK_DELAY,
    CommandRejected,
    DriverError,
    EmergencyStop,
    NotConnected,
    ProtectiveStop,
)

# ur_rtde's client-side limits (rtde_control_interface.h, 1.6.x)
UR_JOINT_VELOCITY_MAX = 3.14  # rad/s
UR_JOINT_ACCELERATION_MAX = 40.0  # rad/s^2
UR_TOOL_VELOCITY_MAX = 3.0  # m/s
UR_TOOL_ACCELERATION_MAX = 150.0  # m/s^2
UR_SERVO_LOOKAHEAD_TIME = (0.03, 0.2)  # s
UR_SERVO_GAIN = (100.0, 2000.0)
CB3_STEP_TIME, E_SERIES_STEP_TIME = 0.008, 0.002  # s
FAILURE_LOOKUP_TIME = 0.3  # s to wait for the receive interface (another socket) to show why a command failed


@dataclass(frozen=True)
class URRobotConfig:
    """Connection and limits of a UR robot driven over ur_rtde.

    host: the controller's address. frequency: RTDE rate (Hz); -1 = the controller's own (500 on
    e-Series, 125 on CB3). lookahead_time (s) and gain: servoJ defaults. max_*: caps checked before
    sending (at most ur_rtde's own). upper_range_registers: let the control script use registers 24-47
    (leaves 0-23 to another RTDE client). connect_timeout / recovery_timeout: s. clear_settle: s to wait
    after clearing the command register before re-uploading the control script (the clear travels on the
    RTDE socket, the script on another: the controller must apply the first before it starts the second).
    """

    host: str
    frequency: float = -1.0
    lookahead_time: float = 0.1
    gain: float = 300.0
    max_joint_speed: float = UR_JOINT_VELOCITY_MAX
    max_joint_acceleration: float = UR_JOINT_ACCELERATION_MAX
    max_tool_speed: float = UR_TOOL_VELOCITY_MAX
    max_tool_acceleration: float = UR_TOOL_ACCELERATION_MAX
    upper_range_registers: bool = False
    connect_timeout: float = 10.0
    recovery_timeout: float = 15.0
    clear_settle: float = 0.05
    verbose: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.host, str) or not self.host.strip():
            raise ValueError(f"URRobotConfig.host must be a non-empty address, got {self.host!r}")
        if not (self.frequency == -1 or (math.isfinite(self.frequency) and 0 < self.frequency <= 500)):
            raise ValueError(f"URRobotConfig.frequency must be -1 (the controller's rate) or in (0, 500] Hz, "
                             f"got {self.frequency}")
        lo, hi = UR_SERVO_LOOKAHEAD_TIME
        if not lo <= self.lookahead_time <= hi:
            raise ValueError(f"URRobotConfig.lookahead_time must be in [{lo}, {hi}] s, got {self.lookahead_time}")
        lo, hi = UR_SERVO_GAIN
        if not lo <= self.gain <= hi:
            raise ValueError(f"URRobotConfig.gain must be in [{lo:.0f}, {hi:.0f}], got {self.gain}")
        for name, cap in (("max_joint_speed", UR_JOINT_VELOCITY_MAX),
                          ("max_joint_acceleration", UR_JOINT_ACCELERATION_MAX),
                          ("max_tool_speed", UR_TOOL_VELOCITY_MAX),
                          ("max_tool_acceleration", UR_TOOL_ACCELERATION_MAX)):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 < v <= cap):
                raise ValueError(f"URRobotConfig.{name} must be in (0, {cap}] (ur_rtde's limit), got {v}")
        for name in ("connect_timeout", "recovery_timeout"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"URRobotConfig.{name} must be > 0 s, got {v}")
        if not (math.isfinite(self.clear_settle) and 0 <= self.clear_settle <= 1.0):
            raise ValueError(f"URRobotConfig.clear_settle must be in [0, 1] s, got {self.clear_settle}")


def _vector(name: str, values, n: int = 6) -> list[float]:
    try:
        out = [float(v) for v in values]
    except (TypeError, ValueError) as e:
        raise CommandRejected(f"{name} must be {n} numbers, got {values!r}") from e
    if len(out) != n:
        raise CommandRejected(f"{name} must have {n} values, got {len(out)}")
    bad = [i for i, v in enumerate(out) if not math.isfinite(v)]
    if bad:
        raise CommandRejected(f"{name} must be finite, got {out} (index {bad[0]})")
    return out


def _within(name: str, value, lo: float, hi: float, unit: str, *, open_low: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as e:
        raise CommandRejected(f"{name} must be a number, got {value!r}") from e
    ok = math.isfinite(v) and (lo < v if open_low else lo <= v) and v <= hi
    if not ok:
        interval = f"({lo}, {hi}]" if open_low else f"[{lo}, {hi}]"
        raise CommandRejected(f"{name} {v} {unit} is outside {interval} {unit}".rstrip())
    return v


class URRobot:
    """A UR arm through ur_rtde. Implements ``drivers.interface`` RobotControl, RobotReceive, RobotIO and
    RobotRecovery (plus ``recover``, ``triggerProtectiveStop``, ``reuploadScript``, ...)."""

    def __init__(self, config: URRobotConfig | str) -> None:
        self.config = config if isinstance(config, URRobotConfig) else URRobotConfig(host=config)
        self._c: Any = None  # RTDEControlInterface
        self._r: Any = None  # RTDEReceiveInterface
        self._io: Any = None  # RTDEIOInterface
        self._db: Any = None  # DashboardClient
        self._step_time = E_SERIES_STEP_TIME
        self._stop_seen_at: float | None = None  # time.monotonic() when a protective stop was first seen

    # ------------------------------------------------------------------------------------ connection
    def connect(self) -> URRobot:
        """Connect the four ur_rtde interfaces (uploads the control script). Raises ``NotConnected``."""
        if self.isConnected():
            return self
        try:
            import dashboard_client
            import rtde_control
            import rtde_io
            import rtde_receive
        except ImportError as e:
            raise NotConnected(f"ur_rtde is not installed ({e}); pip install 'ur-rtde>=1.6,<1.7'") from e
        cfg = self.config
        host = cfg.host
        flags = rtde_control.RTDEControlInterface.FLAG_UPLOAD_SCRIPT
        if cfg.upper_range_registers:
            flags |= rtde_control.RTDEControlInterface.FLAG_UPPER_RANGE_REGISTERS
        if cfg.verbose:
            flags |= rtde_control.RTDEControlInterface.FLAG_VERBOSE
        try:
            self._db = dashboard_client.DashboardClient(host)
            self._db.connect(int(cfg.connect_timeout * 1000))
            self._r = rtde_receive.RTDEReceiveInterface(host, cfg.frequency, [], cfg.verbose,
                                                        cfg.upper_range_registers)
            self._c = rtde_control.RTDEControlInterface(host, cfg.frequency, flags)
            self._io = rtde_io.RTDEIOInterface(host, cfg.verbose, cfg.upper_range_registers)
        except RuntimeError as e:
            self.disconnect()
            raise NotConnected(f"cannot connect to the UR controller at {host}: {e}") from e
        step = float(self._c.getStepTime() or 0.0)
        if cfg.frequency > 0:
            step = 1.0 / cfg.frequency
        elif not 0 < step < 0.1:  # ur_rtde reads get_steptime's answer without waiting for it
            major = int(self._db.polyscopeVersion().split(".")[0] or 5)
            step = E_SERIES_STEP_TIME if major >= 5 else CB3_STEP_TIME
        self._step_time = step
        return self

    def disconnect(self) -> None:
        """Stop the control script (the arm holds) and close every interface."""
        c, self._c = self._c, None
        if c is not None:
            try:
                if c.isConnected() and c.isProgramRunning():
                    c.stopScript()
                c.disconnect()
            except RuntimeError:
                pass
        for name in ("_io", "_r"):
            iface = getattr(self, name)
            setattr(self, name, None)
            if iface is not None:
                try:
                    iface.disconnect()
                except RuntimeError:
                    pass
        db, self._db = self._db, None
        if db is not None:
            try:
                db.disconnect()
            except RuntimeError:
                pass

    def __enter__(self) -> URRobot:
        return self.connect()

    def __exit__(self, *exc) -> None:
        self.disconnect()

    def isConnected(self) -> bool:
        return all(i is not None for i in (self._c, self._r, self._io, self._db)) and bool(
            self._c.isConnected() and self._r.isConnected())

    def isProgramRunning(self) -> bool:
        """True while ur_rtde's control script runs on the controller."""
        return self.isConnected() and bool(self._c.isProgramRunning())

    # ------------------------------------------------------------------------------------ failures
    def _require(self) -> None:
        if self._c is None or self._r is None:
            raise NotConnected(f"URRobot({self.config.host!r}) is not connected: call connect() first")
        if not self._c.isConnected():
            raise NotConnected(f"lost the RTDE connection to {self.config.host}")

    def _check_safety(self, what: str) -> None:
        if self._r.isEmergencyStopped():
            raise EmergencyStop(f"{what}: the emergency stop of {self.config.host} is engaged")
        if self._r.isProtectiveStopped():
            if self._stop_seen_at is None:
                self._stop_seen_at = time.monotonic()
            raise ProtectiveStop(f"{what}: {self.config.host} is in a protective stop (safety mode "
                                 f"{self._r.getSafetyMode()}); recover() after {PROTECTIVE_STOP_UNLOCK_DELAY:.0f} s")

    def _failed(self, what: str) -> DriverError:
        """Why ur_rtde returned False for ``what``."""
        t_end = time.monotonic() + FAILURE_LOOKUP_TIME
        while True:
            try:
                self._check_safety(what)
            except DriverError as e:
                return e
            if time.monotonic() > t_end:
                break
            time.sleep(0.002)
        if not self._c.isConnected():
            return NotConnected(f"{what}: lost the RTDE connection to {self.config.host}")
        if not self._c.isProgramRunning():
            return NotConnected(f"{what}: the ur_rtde control script is not running on {self.config.host} "
                                f"(runtime state {self._r.getRuntimeState()}); reuploadScript() or recover()")
        return DriverError(f"{what}: the controller at {self.config.host} did not complete it")

    def _send(self, what: str, method: str, *args) -> Any:
        """Call ``RTDEControlInterface.<method>``; False from ur_rtde becomes the typed exception of its cause."""
        self._require()
        self._check_safety(what)
        try:
            ok = getattr(self._c, method)(*args)
        except (RuntimeError, ValueError) as e:  # ur_rtde's own checks (should not trigger: ours come first)
            raise CommandRejected(f"{what}: ur_rtde refused it: {e}") from e
        if ok is False:
            raise self._failed(what)
        return ok

    def _stop_command(self, what: str, method: str, *args) -> None:
        """A stop: a no-op when the arm is at rest anyway (protective/emergency stop, no program running)."""
        self._require()
        if self._r.isProtectiveStopped() or self._r.isEmergencyStopped() or not self._c.isProgramRunning():
            return
        ok = getattr(self._c, method)(*args)
        if ok is False and self._c.isProgramRunning() and not self._r.isProtectiveStopped():
            raise self._failed(what)

    def _joint_speed(self, what: str, v) -> float:
        return _within(f"{what} speed", v, 0.0, self.config.max_joint_speed, "rad/s", open_low=True)

    def _joint_accel(self, what: str, a) -> float:
        return _within(f"{what} acceleration", a, 0.0, self.config.max_joint_acceleration, "rad/s^2",
                       open_low=True)

    # ------------------------------------------------------------------------------------ control
    def moveJ(self, q, speed: float = 1.05, acceleration: float = 1.4, asynchronous: bool = False) -> None:
        """Move to joint angles ``q`` (rad) with a trapezoidal profile (rad/s, rad/s^2)."""
        q = _vector("moveJ target", q)
        args = (q, self._joint_speed("moveJ", speed), self._joint_accel("moveJ", acceleration), bool(asynchronous))
        self._send("moveJ", "moveJ", *args)

    def moveL(self, pose, speed: float = 0.25, acceleration: float = 1.2, asynchronous: bool = False) -> None:
        """Straight-line TCP move to ``pose`` [x, y, z, rx, ry, rz] (m, rad) at ``speed`` (m/s, m/s^2)."""
        pose = _vector("moveL pose", pose)
        v = _within("moveL speed", speed, 0.0, self.config.max_tool_speed, "m/s", open_low=True)
        a = _within("moveL acceleration", acceleration, 0.0, self.config.max_tool_acceleration, "m/s^2",
                    open_low=True)
        self._send("moveL", "moveL", pose, v, a, bool(asynchronous))

    def servoJ(self, q, speed: float, acceleration: float, time: float, lookahead_time: float,
               gain: float) -> None:
        """Stream one joint target (rad) valid for ``time`` s (non-blocking). ``speed`` and ``acceleration`` are
        unused by the controller but checked as ur_rtde does; lookahead in [0.03, 0.2] s, gain in [100, 2000]."""
        q = _vector("servoJ target", q)
        v = _within("servoJ speed", speed, 0.0, self.config.max_joint_speed, "rad/s")
        a = _within("servoJ acceleration", acceleration, 0.0, self.config.max_joint_acceleration, "rad/s^2")
        t = _within("servoJ time", time, 0.0, 1.0, "s")
        lo, hi = UR_SERVO_LOOKAHEAD_TIME
        la = _within("servoJ lookahead_time", lookahead_time, lo, hi, "s")
        lo, hi = UR_SERVO_GAIN
        g = _within("servoJ gain", gain, lo, hi, "")
        self._send("servoJ", "servoJ", q, v, a, t, la, g)

    def speedJ(self, qd, acceleration: float = 0.5, time: float = 0.0) -> None:
        """Accelerate to joint velocities ``qd`` (rad/s) at ``acceleration`` (rad/s^2); ``time`` > 0 (s) makes
        the command expire. Non-blocking."""
        qd = _vector("speedJ velocity", qd)
        cap = self.config.max_joint_speed
        for i, v in enumerate(qd):
            if abs(v) > cap:
                raise CommandRejected(f"speedJ velocity of joint {i} {v} rad/s is beyond {cap} rad/s")
        a = self._joint_accel("speedJ", acceleration)
        t = _within("speedJ time", time, 0.0, 1e6, "s")
        self._send("speedJ", "speedJ", qd, a, t)

    def servoStop(self, a: float = 10.0) -> None:
        """Stop servoing, decelerating at ``a``."""
        self._stop_command("servoStop", "servoStop", _within("servoStop deceleration", a, 0.0, 1e3, "",
                                                                   open_low=True))

    def speedStop(self, a: float = 10.0) -> None:
        """Stop speedJ, decelerating at ``a`` (rad/s^2)."""
        self._stop_command("speedStop", "speedStop", _within("speedStop deceleration", a, 0.0, 1e3,
                                                                   "rad/s^2", open_low=True))

    def stopJ(self, a: float = 2.0, asynchronous: bool = False) -> None:
        """Decelerate every joint to rest at ``a`` (rad/s^2)."""
        a = _within("stopJ deceleration", a, 0.0, 1e3, "rad/s^2", open_low=True)
        self._stop_command("stopJ", "stopJ", a, bool(asynchronous))

    def stopL(self, a: float = 10.0, asynchronous: bool = False) -> None:
        """Decelerate the TCP to rest at ``a`` (m/s^2)."""
        a = _within("stopL deceleration", a, 0.0, 1e3, "m/s^2", open_low=True)
        self._stop_command("stopL", "stopL", a, bool(asynchronous))

    def initPeriod(self):
        """Start of a control period (ur_rtde's steady-clock time point); pass it to ``waitPeriod``."""
        self._require()
        return self._c.initPeriod()

    def waitPeriod(self, t_cycle_start) -> None:
        """Sleep (then spin) until one control period after ``t_cycle_start``."""
        if self._c is None:
            raise NotConnected(f"URRobot({self.config.host!r}) is not connected: call connect() first")
        self._c.waitPeriod(t_cycle_start)

    def getStepTime(self) -> float:
        """The control period (s): 0.002 on e-Series, 0.008 on CB3 (or 1/frequency)."""
        return self._step_time

    def getAsyncOperationProgress(self) -> int:
        """< 0 when no asynchronous move runs, else its progress."""
        self._require()
        return int(self._c.getAsyncOperationProgress())

    def isSteady(self) -> bool:
        self._require()
        return bool(self._c.isSteady())

    def triggerProtectiveStop(self) -> None:
        """Put the robot into a protective stop (for tests and rehearsals)."""
        self._require()
        self._c.triggerProtectiveStop()  # ur_rtde returns False: the stop pauses its script
        t_end = time.monotonic() + 1.0
        while not self._r.isProtectiveStopped():
            if time.monotonic() > t_end:
                raise DriverError(f"triggerProtectiveStop: {self.config.host} did not enter a protective stop")
            time.sleep(0.002)
        self._stop_seen_at = time.monotonic()

    def sendCustomScriptFunction(self, function_name: str, script: str) -> None:
        """Run URScript lines as ``def function_name(): ... end`` (stops and re-uploads the control script)."""
        self._send(f"sendCustomScriptFunction({function_name})", "sendCustomScriptFunction", function_name,
                   script)

    def reuploadScript(self) -> None:
        """Upload ur_rtde's control script again and wait until it runs."""
        self._require()
        if not self._c.isProgramRunning():
            # Clear the command register first, or the new script would run the last command left in it
            # (e.g. the servoJ target that tripped the stop). ur_rtde writes "no command" whenever it refuses
            # a command because its script is not running. That write goes over RTDE and the upload over the
            # script port: without a pause the new script can start before the controller has the clear.
            self._c.speedStop(10.0)
            time.sleep(self.config.clear_settle)
        if not self._c.reuploadScript():
            raise NotConnected(f"reuploadScript: could not send the control script to {self.config.host}")
        t_end = time.monotonic() + self.config.recovery_timeout
        while not self._c.isProgramRunning():
            if time.monotonic() > t_end:
                raise self._failed("reuploadScript")
            time.sleep(0.01)

    # ------------------------------------------------------------------------------------ receive
    def _recv(self):
        self._require()
        return self._r

    def getActualQ(self) -> list[float]:
        return list(self._recv().getActualQ())

    def getActualQd(self) -> list[float]:
        return list(self._recv().getActualQd())

    def getTargetQ(self) -> list[float]:
        return list(self._recv().getTargetQ())

    def getTargetQd(self) -> list[float]:
        return list(self._recv().getTargetQd())

    def getActualTCPPose(self) -> list[float]:
        return list(self._recv().getActualTCPPose())

    def getActualTCPSpeed(self) -> list[float]:
        return list(self._recv().getActualTCPSpeed())

    def getTimestamp(self) -> float:
        """Controller time since it started (s)."""
        return float(self._recv().getTimestamp())

    def isProtectiveStopped(self) -> bool:
        return bool(self._recv().isProtectiveStopped())

    def isEmergencyStopped(self) -> bool:
        return bool(self._recv().isEmergencyStopped())

    def getRobotMode(self) -> int:
        return int(self._recv().getRobotMode())

    def getSafetyMode(self) -> int:
        return int(self._recv().getSafetyMode())

    def getRuntimeState(self) -> int:
        """0 stopping, 1 stopped, 2 playing, 3 pausing, 4 paused, 5 resuming."""
        return int(self._recv().getRuntimeState())

    # ------------------------------------------------------------------------------------ IO
    def setStandardDigitalOut(self, output_id: int, signal_level: bool) -> None:
        if not (isinstance(output_id, int) and 0 <= output_id <= 7):
            raise CommandRejected(f"standard digital output id {output_id!r} must be in 0..7")
        self._require()
        if not self._io.setStandardDigitalOut(output_id, bool(signal_level)):
            raise DriverError(f"setStandardDigitalOut({output_id}, {bool(signal_level)}) failed on "
                              f"{self.config.host}")

    def setToolDigitalOut(self, output_id: int, signal_level: bool) -> None:
        if not (isinstance(output_id, int) and 0 <= output_id <= 1):
            raise CommandRejected(f"tool digital output id {output_id!r} must be 0 or 1")
        self._require()
        if not self._io.setToolDigitalOut(output_id, bool(signal_level)):
            raise DriverError(f"setToolDigitalOut({output_id}, {bool(signal_level)}) failed on {self.config.host}")

    def getDigitalOutState(self, output_id: int) -> bool:
        """Standard digital output 0..7 (as the simulated robot numbers them)."""
        if not (isinstance(output_id, int) and 0 <= output_id <= 7):
            raise CommandRejected(f"standard digital output id {output_id!r} must be in 0..7")
        return bool(self._recv().getDigitalOutState(output_id))

    def getToolDigitalOutState(self, output_id: int) -> bool:
        """Tool digital output 0 or 1 (ur_rtde's outputs 16 and 17)."""
        if not (isinstance(output_id, int) and 0 <= output_id <= 1):
            raise CommandRejected(f"tool digital output id {output_id!r} must be 0 or 1")
        return bool(self._recv().getDigitalOutState(16 + output_id))

    def getDigitalInState(self, input_id: int) -> bool:
        """Digital input in ur_rtde's numbering: 0..7 standard, 8..15 configurable, 16..17 tool."""
        if not (isinstance(input_id, int) and 0 <= input_id <= 17):
            raise CommandRejected(f"digital input id {input_id!r} must be in 0..17 (16, 17: tool inputs)")
        return bool(self._recv().getDigitalInState(input_id))

    def getToolDigitalInState(self, input_id: int) -> bool:
        """Tool digital input 0 or 1 (ur_rtde's inputs 16 and 17), e.g. an RG2's grip-detected line."""
        if not (isinstance(input_id, int) and 0 <= input_id <= 1):
            raise CommandRejected(f"tool digital input id {input_id!r} must be 0 or 1")
        return bool(self._recv().getDigitalInState(16 + input_id))

    # ------------------------------------------------------------------------------------ recovery
    def unlockProtectiveStop(self) -> None:
        """Dashboard ``unlock protective stop``; ``CommandRejected`` until 5 s after the stop."""
        if self._db is None:
            raise NotConnected(f"URRobot({self.config.host!r}) is not connected: call connect() first")
        try:
            self._db.unlockProtectiveStop()
        except RuntimeError as e:
            raise CommandRejected(f"unlockProtectiveStop refused by {self.config.host}: {e}") from e
        self._stop_seen_at = None

    def closeSafetyPopup(self) -> None:
        if self._db is None:
            raise NotConnected(f"URRobot({self.config.host!r}) is not connected: call connect() first")
        self._db.closeSafetyPopup()

    def recover(self) -> None:
        """Back to a running control script after a protective stop: wait until 5 s after the stop, unlock it,
        close the safety popup, re-upload the script. Raises ``EmergencyStop`` (needs a person) or the last
        refusal after ``recovery_timeout``."""
        self._require()
        if self._r.isEmergencyStopped():
            raise EmergencyStop(f"recover: the emergency stop of {self.config.host} is engaged; release it by hand")
        t_end = time.monotonic() + self.config.recovery_timeout
        if self._r.isProtectiveStopped():
            if self._stop_seen_at is not None:
                time.sleep(max(0.0, self._stop_seen_at + PROTECTIVE_STOP_UNLOCK_DELAY - time.monotonic()))
            while True:
                try:
                    self.unlockProtectiveStop()
                    break
                except CommandRejected:
                    if time.monotonic() > t_end:
                        raise
                    time.sleep(0.2)
            self.closeSafetyPopup()
            while self._r.isProtectiveStopped():
                if time.monotonic() > t_end:
                    raise ProtectiveStop(f"recover: {self.config.host} still reports a protective stop")
                time.sleep(0.005)
        if not self._c.isProgramRunning():
            self.reuploadScript()
        self._stop_seen_at = None
