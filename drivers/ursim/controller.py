"""The emulated UR controller: register file, program and safety state, and the real-time control loop.

One thread runs the loop at the robot's period (500 Hz on e-Series). Each period it
  1. runs queued work from the servers (dashboard requests, uploaded programs),
  2. takes the inputs the RTDE clients wrote (registers, digital outputs) in arrival order, one servoJ
     target per period (``_take_packages``: a jitter buffer),
  3. runs one iteration of the running program (dispatching commands to the backing robot),
  4. calls ``robot.step_period()`` once,
  5. checks safety (a protective stop pauses the program) and publishes a ``Snapshot`` to the RTDE clients.
Every call into the backing robot happens on this thread. Units: s, rad, m.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass

from drivers.interface import CommandRejected, DriverError, ProtectiveStop
from drivers.ursim import variables as V
from drivers.ursim.control_script import Cmd, ControlScript, Registers, ScriptError, is_control_script, register_offset
from drivers.ursim.programs import ScriptText, StatementProgram
from drivers.ursim.state import Snapshot

log = logging.getLogger("drivers.ursim")



@dataclass(frozen=True)
class EmulatorConfig:
    """What the emulated controller reports about itself, and its loop's timing.

    period: control period (s); 0.002 = e-Series (500 Hz), 0.008 = CB3 (125 Hz). ``None`` takes the robot's
        ``getStepTime()``.
    controller_version: the RTDE 'v' answer (major, minor, bugfix, build); major >= 5 tells ur_rtde e-Series.
    unlock_delay: s after a protective stop, on the controller's clock (the backing robot's, which RTDE
        publishes as ``timestamp``), before the dashboard accepts ``unlock protective stop``.
    resync_after: s behind schedule after which the loop gives up catching up and restarts its clock.
    max_servo_lag: s of servoJ targets the loop may hold queued when it falls behind its clients (a stall of
        the emulator's host); up to that it applies them one per period, as the client streamed them, and runs
        its periods back to back until the queue is empty. Beyond it the oldest are applied at once (merged
        into one step, which the backing robot may protective-stop on) and the log says the host is too slow.
    """

    period: float | None = None
    controller_version: tuple[int, int, int, int] = (5, 11, 1, 108318)
    polyscope_version: str = "URSoftware 5.11.1.108318 (Mar 22 2021)"
    serial_number: str = "20195500123"
    robot_model: str = "UR5"
    unlock_delay: float = 5.0
    resync_after: float = 0.25
    max_servo_lag: float = 2.0

    def __post_init__(self) -> None:
        if self.period is not None and not 0.0005 <= self.period <= 0.05:
            raise ValueError(f"EmulatorConfig.period must be in [0.0005, 0.05] s, got {self.period}")
        if self.unlock_delay < 0:
            raise ValueError(f"EmulatorConfig.unlock_delay must be >= 0 s, got {self.unlock_delay}")
        if not self.max_servo_lag > 0:
            raise ValueError(f"EmulatorConfig.max_servo_lag must be > 0 s, got {self.max_servo_lag}")


@dataclass
class LoopStats:
    """Timing of the control loop (s)."""

    periods: int = 0
    late_periods: int = 0  # periods that started more than one period late
    resyncs: int = 0
    max_lateness: float = 0.0
    max_servo_backlog: int = 0  # most register packages left queued after a period (servo targets held back)
    merged_servo_targets: int = 0  # servoJ targets applied together because the queue exceeded max_servo_lag
    max_work: float = 0.0  # longest time spent inside one period


class Controller:
    """The emulated controller around a backing robot (``drivers.pybullet`` SimRobot or anything with its API)."""

    def __init__(self, robot, config: EmulatorConfig | None = None) -> None:
        self.robot = robot
        self.config = config or EmulatorConfig()
        self.period = float(self.config.period or robot.getStepTime())
        self.regs = Registers()
        self._lock = threading.Lock()  # guards what client threads write: inputs, io events
        # RTDE input packages in arrival order: register writes and digital-output events (kind, mask, levels),
        # kept in one queue so that an output (a release) stays in step with the servo targets streamed around it
        self._packages: deque[tuple[dict[int, int], dict[int, float], list[tuple[str, int, int]]]] = deque()
        self._extra: dict[str, object] = {}
        self._tasks: queue.SimpleQueue = queue.SimpleQueue()
        self._publishers: set = set()
        self._publishers_lock = threading.Lock()
        self.program: ControlScript | StatementProgram | None = None
        self.secondary: list[StatementProgram] = []
        self.program_name = "<unnamed>"
        self.runtime_state = V.RUNTIME_STOPPED
        self.protective_stopped = False
        self.stop_time: float | None = None  # the controller's clock (robot timestamp, s) at the last protective stop
        self.safety_popup = False
        self.popup: str | None = None
        self.messages: list[str] = []  # recent controller log lines (also sent as RTDE text messages)
        self.stats = LoopStats()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._tick = 0
        self._has = {n: callable(getattr(robot, n, None)) for n in (
            "getTargetQd", "getTargetTCPPose", "getTargetTCPSpeed", "getDigitalOutState", "getToolDigitalOutState",
            "setConfigurableDigitalOut", "getActualDigitalInputBits")}
        self._snapshot = self._make_snapshot(0.0)

    # --- threads other than the loop ---------------------------------------------------------------
    @property
    def snapshot(self) -> Snapshot:
        """The state published in the last period."""
        return self._snapshot

    def write_inputs(self, values: dict[str, object]) -> None:
        """Queue one RTDE input data package (called by RTDE session threads)."""
        ints: dict[int, int] = {}
        doubles: dict[int, float] = {}
        io: list[tuple[str, int, int]] = []
        with self._lock:
            for name in ("standard", "configurable", "tool"):
                mask = values.get(f"{name}_digital_output_mask")
                if mask:
                    io.append((name, int(mask), int(values.get(f"{name}_digital_output", 0))))
            for name, v in values.items():
                m = V.REGISTER_PATTERN.match(name)
                if m and m.group(2) == "int":
                    ints[int(m.group(3))] = int(v)
                elif m and m.group(2) == "double":
                    doubles[int(m.group(3))] = float(v)
                elif not name.endswith("digital_output_mask") and not name.endswith("digital_output"):
                    self._extra[name] = v
            if ints or doubles or io:
                self._packages.append((ints, doubles, io))

    def _take_packages(self) -> None:
        """Apply the queued input packages, in order, but at most one servoJ target per period.

        A real controller reads its registers once per cycle, so two servoJ targets arriving within one
        cycle (client jitter) make it jump two steps; its look-ahead filter smooths that out. The backing
        robot has no such filter (and protective-stops on a step beyond the joint speed limit), so the
        emulator delays the second target by a period instead: a jitter buffer. The same buffer absorbs the
        emulator's own stalls (a rendered frame, a host busy with other work): the targets wait, each is
        applied in its own period, and the loop runs periods back to back until it has caught up (``run``),
        so the arm follows the streamed trajectory, later but step for step, with the digital outputs in
        their place among the targets. Only a queue beyond ``max_servo_lag`` is applied at once.
        """
        off = self.program.off if isinstance(self.program, ControlScript) else None
        max_pending = max(1, round(self.config.max_servo_lag / self.period))
        regs = self.regs
        servo_seen = False
        io_events: list[tuple[str, int, int]] = []
        lag_warning = None  # noted after the lock: note() sends to the RTDE clients, which must not hold it
        with self._lock:
            pkgs = self._packages
            while pkgs:
                ints, doubles, io = pkgs[0]
                is_servo = off is not None and ints.get(off) == Cmd.SERVOJ
                if is_servo and servo_seen:
                    if len(pkgs) <= max_pending:
                        break
                    self.stats.merged_servo_targets += 1
                    if self.stats.merged_servo_targets == 1:
                        lag_warning = (f"the loop fell {len(pkgs) * self.period:.2f} s behind the servo stream "
                                       f"(beyond max_servo_lag {self.config.max_servo_lag} s): servoJ targets "
                                       "applied together; the host is too slow for the emulator to keep real time")
                pkgs.popleft()
                for k, v in ints.items():
                    regs.in_int[k] = v
                for k, v in doubles.items():
                    regs.in_double[k] = v
                io_events.extend(io)
                servo_seen = servo_seen or is_servo
            self.stats.max_servo_backlog = max(self.stats.max_servo_backlog, len(pkgs))
        if lag_warning is not None:
            self.note(lag_warning, logging.WARNING)
        self._apply_outputs(io_events)

    def _apply_outputs(self, events: list[tuple[str, int, int]]) -> None:
        """Set the digital outputs of RTDE output events (kind, mask, levels), in order."""
        for kind, mask, value in events:
            for i in range(8):
                if mask >> i & 1:
                    self._set_digital_out(kind, i, bool(value >> i & 1))

    @property
    def behind_clients(self) -> bool:
        """True while input packages wait in the jitter buffer (the loop then does not sleep)."""
        return bool(self._packages)

    def _flush_packages(self) -> None:
        """Apply every queued register write now (the latest value of each register wins, as on a real
        controller, whose registers are plain values): after a protective stop the jitter buffer must not
        replay servo targets from before the stop into the program that runs after the recovery."""
        with self._lock:
            pkgs, self._packages = self._packages, deque()
        for ints, doubles, io in pkgs:
            for k, v in ints.items():
                self.regs.in_int[k] = v
            for k, v in doubles.items():
                self.regs.in_double[k] = v
            self._apply_outputs(io)

    def call(self, fn: Callable[[], object], timeout: float = 5.0) -> object:
        """Run ``fn`` on the control loop thread (between periods) and return its result."""
        if threading.current_thread() is self._thread or self._thread is None:
            return fn()
        fut: Future = Future()
        self._tasks.put((fn, fut))
        return fut.result(timeout=timeout)

    def add_publisher(self, publisher) -> None:
        """``publisher.publish(snapshot, tick)`` is called at the end of every period."""
        with self._publishers_lock:
            self._publishers.add(publisher)

    def remove_publisher(self, publisher) -> None:
        with self._publishers_lock:
            self._publishers.discard(publisher)

    def note(self, message: str, level: int = logging.INFO) -> None:
        """Log a controller message; warnings also go to the RTDE clients as text messages ('M')."""
        log.log(level, message)
        self.messages = [*self.messages[-49:], message]
        if level >= logging.WARNING:
            with self._publishers_lock:
                publishers = list(self._publishers)
            for p in publishers:
                send = getattr(p, "send_text", None)
                if send is not None:
                    send(message, 1 if level >= logging.ERROR else 2)

    # --- program management (loop thread) ----------------------------------------------------------
    def load_program(self, script: ScriptText) -> str:
        """Start an uploaded program; returns a one-line result (what a real controller would log)."""
        if script.kind == "sec":
            self.secondary.append(StatementProgram(script, self.period, self._set_digital_out, self.note,
                                                   self._write_output_register))
            return f"secondary program {script.name} started"
        if self.protective_stopped or self.robot.isEmergencyStopped():
            self.note(f"program {script.name} not started: the robot is not in normal safety mode")
            return "refused"
        if is_control_script(script.text):
            # register writes the client sent before the upload take effect first (a real controller applies
            # RTDE inputs within a cycle, long before it has parsed an upload): the new script must not start
            # on a command from before it, still waiting in the jitter buffer or in an RTDE socket
            with self._publishers_lock:
                publishers = list(self._publishers)
            for p in publishers:
                pump = getattr(p, "pump", None)
                if pump is not None:
                    pump()
            self._flush_packages()
            self.program = ControlScript(self.robot, self.regs, self.period, register_offset(script.text),
                                         self.note)
        else:
            self.program = StatementProgram(script, self.period, self._set_digital_out, self.note,
                                            self._write_output_register)
        self.program_name = script.name
        self.runtime_state = V.RUNTIME_PLAYING
        self.note(f"program {script.name} started")
        return "started"

    def stop_program(self, reason: str = "stopped") -> bool:
        """Stop the running (or paused) program; False if there was none."""
        had = self.program is not None
        if isinstance(self.program, ControlScript):
            self._safe_robot_call(lambda: self.robot.stopJ(2.0, True))
        self.program = None
        self.runtime_state = V.RUNTIME_STOPPED
        if had:
            self.note(f"program {self.program_name} {reason}")
        return had

    def pause_program(self) -> bool:
        if self.runtime_state != V.RUNTIME_PLAYING:
            return False
        self.runtime_state = V.RUNTIME_PAUSED
        self._safe_robot_call(lambda: self.robot.stopJ(2.0, True))
        return True

    def play_program(self) -> bool:
        if self.program is None or self.protective_stopped:
            return False
        if isinstance(self.program, ControlScript):
            self.program.pending = None
        self.runtime_state = V.RUNTIME_PLAYING
        return True

    def unlock_protective_stop(self) -> tuple[bool, str]:
        """The dashboard's ``unlock protective stop``: refused until ``unlock_delay`` s after the stop on the
        controller's clock, the backing robot's (one clock for the delay and the robot's own check: a loop that
        runs slower than real time while the arm stands stopped delays the unlock, never refuses it for good)."""
        if not self.protective_stopped:
            return True, "not protective-stopped"
        waited = float(self.robot.getTimestamp()) - (self.stop_time or 0.0)
        if waited < self.config.unlock_delay:
            return False, f"{waited:.2f} s after the stop"
        try:
            self.robot.unlockProtectiveStop()
        except CommandRejected as e:
            return False, str(e)
        self.protective_stopped = bool(self.robot.isProtectiveStopped())
        return not self.protective_stopped, "unlocked"

    def close_safety_popup(self) -> None:
        self.safety_popup = False
        fn = getattr(self.robot, "closeSafetyPopup", None)
        if callable(fn):
            self._safe_robot_call(fn)

    # --- the loop ----------------------------------------------------------------------------------
    def start(self) -> None:
        """Run the control loop in a daemon thread."""
        self._thread = threading.Thread(target=self.run, name="ursim-control", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def run(self) -> None:
        """The real-time loop: one period every ``self.period`` s of wall time until ``stop()``."""
        self._thread = threading.current_thread()
        next_t = time.perf_counter()
        while not self._stop.is_set():
            start = time.perf_counter()
            lateness = start - next_t
            if lateness > self.period:
                self.stats.late_periods += 1
            self.stats.max_lateness = max(self.stats.max_lateness, lateness)
            try:
                self.step()
            except Exception as e:  # the loop must survive anything: clients would hang on a dead controller
                log.exception("controller period failed")
                self.note(f"controller fault: {e!r}", logging.ERROR)
                self.stop_program("stopped by a controller fault")
            work = time.perf_counter() - start
            self.stats.max_work = max(self.stats.max_work, work)
            next_t += self.period
            now = time.perf_counter()
            if now - next_t > self.config.resync_after:
                self.stats.resyncs += 1
                next_t = now
            elif next_t > now:
                if self.behind_clients:  # targets wait: take the next one now, and keep the schedule from here
                    next_t = now
                else:
                    time.sleep(next_t - now)

    def step(self) -> None:
        """One controller period."""
        t0 = time.perf_counter()
        self._run_tasks()
        self._take_packages()
        self._run_programs()
        try:
            self.robot.step_period()
        except DriverError as e:
            self.note(f"robot step failed: {e}")
        self._check_safety()
        self._tick += 1
        self.stats.periods += 1
        self._snapshot = self._make_snapshot(time.perf_counter() - t0)
        with self._publishers_lock:
            publishers = list(self._publishers)
        for p in publishers:
            p.publish(self._snapshot, self._tick)

    def _run_tasks(self) -> None:
        while True:
            try:
                fn, fut = self._tasks.get_nowait()
            except queue.Empty:
                return
            try:
                fut.set_result(fn())
            except Exception as e:  # handed to the caller's thread
                fut.set_exception(e)

    def _run_programs(self) -> None:
        for sec in list(self.secondary):
            if not sec.tick():
                self.secondary.remove(sec)
        if self.program is None or self.runtime_state != V.RUNTIME_PLAYING:
            return
        try:
            alive = self.program.tick()
        except ProtectiveStop:
            return  # _check_safety pauses the program
        except (ScriptError, CommandRejected, DriverError, ValueError, TypeError) as e:
            self.note(f"runtime error in {self.program_name}: {e}", logging.ERROR)
            self.stop_program("stopped by the runtime error")
            return
        if not alive:
            self.stop_program("ended")

    def _check_safety(self) -> None:
        ps = bool(self.robot.isProtectiveStopped())
        if ps and not self.protective_stopped:
            self.protective_stopped = True
            self._flush_packages()
            self.safety_popup = True
            self.stop_time = float(self.robot.getTimestamp())
            reason = getattr(self.robot, "protective_stop_reason", "")
            self.note(f"protective stop{': ' + reason if reason else ''}", logging.WARNING)
            if self.runtime_state == V.RUNTIME_PLAYING:
                self.runtime_state = V.RUNTIME_PAUSED
        elif not ps and self.protective_stopped:
            self.protective_stopped = False

    def _set_digital_out(self, kind: str, index: int, level: bool) -> None:
        if kind == "tool":
            self.robot.setToolDigitalOut(index, level)
        elif kind == "standard":
            self.robot.setStandardDigitalOut(index, level)
        elif self._has["setConfigurableDigitalOut"]:
            self.robot.setConfigurableDigitalOut(index, level)
        else:
            self.note(f"configurable digital output {index} not modelled by the backing robot")

    def _write_output_register(self, kind: str, index: int, value: float) -> None:
        if not 0 <= index < V.N_REGISTERS:
            self.note(f"output register {index} does not exist (0..{V.N_REGISTERS - 1})", logging.WARNING)
        elif kind == "int":
            self.regs.out_int[index] = int(value)
        else:
            self.regs.out_double[index] = float(value)

    def _safe_robot_call(self, fn: Callable[[], object]) -> None:
        try:
            fn()
        except DriverError as e:
            self.note(f"{e}")

    def _make_snapshot(self, work: float) -> Snapshot:
        r = self.robot
        q = tuple(map(float, r.getActualQ()))
        tcp = tuple(map(float, r.getActualTCPPose()))
        ps, es = bool(r.isProtectiveStopped()), bool(r.isEmergencyStopped())
        if es:
            safety_bits = V.SAFETY_STATUS_EMERGENCY_STOPPED | V.SAFETY_STATUS_ROBOT_EMERGENCY_STOPPED
        elif ps:
            safety_bits = V.SAFETY_STATUS_PROTECTIVE_STOPPED
        else:
            safety_bits = V.SAFETY_STATUS_NORMAL
        status = V.ROBOT_STATUS_POWER_ON
        if self.runtime_state == V.RUNTIME_PLAYING:
            status |= V.ROBOT_STATUS_PROGRAM_RUNNING
        dout = 0  # bits 0-7 standard, 8-15 configurable, 16-17 tool
        if self._has["getDigitalOutState"]:
            for i in range(8):
                if r.getDigitalOutState(i):
                    dout |= 1 << i
        if self._has["getToolDigitalOutState"]:
            for i in range(2):
                if r.getToolDigitalOutState(i):
                    dout |= 1 << (16 + i)
        din = int(r.getActualDigitalInputBits()) if self._has["getActualDigitalInputBits"] else 0
        script = self.program if isinstance(self.program, ControlScript) else None
        payload = script.payload if script else (0.0, (0.0, 0.0, 0.0))
        return Snapshot(
            timestamp=float(r.getTimestamp()),
            q=q,
            qd=tuple(map(float, r.getActualQd())),
            target_q=tuple(map(float, r.getTargetQ())),
            target_qd=tuple(map(float, r.getTargetQd())) if self._has["getTargetQd"] else (0.0,) * 6,
            tcp_pose=tcp,
            tcp_speed=tuple(map(float, r.getActualTCPSpeed())),
            target_tcp_pose=tuple(map(float, r.getTargetTCPPose())) if self._has["getTargetTCPPose"] else tcp,
            target_tcp_speed=(tuple(map(float, r.getTargetTCPSpeed())) if self._has["getTargetTCPSpeed"]
                              else (0.0,) * 6),
            robot_mode=int(r.getRobotMode()),
            safety_mode=int(r.getSafetyMode()),
            runtime_state=self.runtime_state,
            robot_status_bits=status,
            safety_status_bits=safety_bits,
            digital_out_bits=dout,
            digital_in_bits=din,
            execution_time=work,
            payload=float(payload[0]),
            payload_cog=tuple(payload[1]),
            out_int=tuple(self.regs.out_int),
            out_double=tuple(self.regs.out_double),
            in_int=tuple(self.regs.in_int),
            in_double=tuple(self.regs.in_double),
            extra=dict(self._extra),
        )
