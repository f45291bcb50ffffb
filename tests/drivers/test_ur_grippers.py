"""Real-cell grippers without hardware.

Robotiq 2F-85: the driver's real socket code talks to ``URCapEmulator``, a TCP server on a loopback port
that speaks the Robotiq Gripper URCap's ASCII protocol (``SET ... -> ack``, ``GET VAR -> VAR value``) over a
model of the gripper: activation takes time, a request takes effect a command cycle later (``PRE`` echoes
it then, and until then ``OBJ`` still describes the previous move), the fingers travel at the commanded
speed (SPE 0..255 -> 20..150 mm/s over the 85 mm stroke) and stop on an object between them (``OBJ 2``).

OnRobot RG2: a recording fake robot with ur_rtde's method names checks the exact URScript and tool-I/O
calls; an RG2 model behind it drives the analog width signal with the URCap's scaling.
"""

from __future__ import annotations

import math
import re
import socket
import threading
import time

import pytest

from drivers.interface import CommandRejected, Gripper, GripperError, NotConnected
from drivers.ur.rg2 import (
    RG2,
    RG2Config,
    rg_grip_script,
    voltage_from_width,
    width_from_voltage,
)
from drivers.ur.robotiq import (
    STROKE,
    ObjectStatus,
    Robotiq2F85,
    Robotiq2F85Config,
    count_to_speed,
    speed_to_count,
)

# ----------------------------------------------------------------------------------------------------
# Robotiq URCap emulator
# ----------------------------------------------------------------------------------------------------

COUNTS_PER_M = 255 / STROKE


class URCapEmulator:
    """The Robotiq Gripper URCap's socket server in front of a 2F-85 model.

    Args:
        object_width: width of an object between the fingers (m), or None.
        activation_time: how long activation takes (s).
        command_delay: time before a SET takes effect on the gripper (s).
        get_newline: end GET replies with a newline (as the URCap does); False sends bare 'VAR value'.
    """

    def __init__(self, object_width: float | None = None, activation_time: float = 0.05,
                 command_delay: float = 0.01, get_newline: bool = True) -> None:
        self.object_width = object_width
        self.activation_time = activation_time
        self.command_delay = command_delay
        self.get_newline = get_newline
        self.mute = False  # stop answering (the URCap or the network hangs)
        self.estop = False  # GET answers '?', as during an emergency stop
        self.log: list[str] = []
        self._lock = threading.Lock()
        self._reg = {"ACT": 0, "GTO": 0, "ATR": 0, "ARD": 0, "FOR": 0, "SPE": 0, "POS": 0}
        self._sta, self._pre, self._obj, self._flt = 0, 0, 0, 0
        self._pos = 0.0  # finger position (counts)
        self._t_active = math.inf
        self._motion: tuple[float, float, float, float, int] | None = None  # t0, p0, stop, rate, obj_at_stop
        self._pending: list[tuple[float, dict[str, int]]] = []
        self._server = socket.create_server(("127.0.0.1", 0))
        self._server.settimeout(0.05)
        self.port = self._server.getsockname()[1]
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._accept, daemon=True)]
        self._threads[0].start()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2)
        self._server.close()

    # -- gripper model --------------------------------------------------------------------------------

    def _advance(self, now: float) -> None:
        while self._pending and self._pending[0][0] <= now:
            t, regs = self._pending.pop(0)
            self._settle_motion(t)
            self._apply(t, regs)
        self._settle_motion(now)

    def _settle_motion(self, now: float) -> None:
        if self._sta == 1 and now >= self._t_active:
            self._sta, self._pos = 3, 0.0  # activation ends with the fingers open
        if self._motion is None:
            return
        t0, p0, stop, rate, obj_at_stop = self._motion
        p = p0 + math.copysign(rate * (now - t0), stop - p0)
        if (stop - p) * (stop - p0) <= 0:  # reached (or passed) the stop point
            self._pos, self._obj, self._motion = stop, obj_at_stop, None
        else:
            self._pos = p

    def _apply(self, t: float, regs: dict[str, int]) -> None:
        was_active = self._reg["ACT"]
        self._reg.update(regs)
        if "ACT" in regs:
            if regs["ACT"] == 0:
                self._sta, self._obj, self._motion = 0, 0, None
            elif not was_active:
                self._sta, self._t_active = 1, t + self.activation_time
        if self._sta != 3:
            return
        if self._reg["GTO"] and ("POS" in regs or "GTO" in regs):
            self._pre = target = self._reg["POS"]
            rate = (20 + 130 * self._reg["SPE"] / 255) * 1e-3 * COUNTS_PER_M  # counts/s
            stop, obj_at_stop = float(target), int(ObjectStatus.AT_DEST)
            if self.object_width is not None and target > self._pos:
                contact = (STROKE - self.object_width) * COUNTS_PER_M
                if self._pos - 1e-9 <= contact < target:
                    stop, obj_at_stop = contact, int(ObjectStatus.STOPPED_INNER_OBJECT)
            self._obj = int(ObjectStatus.MOVING)
            self._motion = (t, self._pos, stop, rate, obj_at_stop)
        elif "GTO" in regs and not self._reg["GTO"]:
            self._motion = None  # GTO 0 stops the fingers where they are

    def _get(self, name: str) -> int:
        if name in ("STA", "PRE", "OBJ", "FLT"):
            return {"STA": self._sta, "PRE": self._pre, "OBJ": self._obj, "FLT": self._flt}[name]
        if name == "POS":
            return round(self._pos)
        return self._reg[name]

    @property
    def width(self) -> float:
        with self._lock:
            self._advance(time.monotonic())
            return STROKE - self._pos / COUNTS_PER_M

    # -- server ---------------------------------------------------------------------------------------

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._server.accept()
            except TimeoutError:
                continue
            t = threading.Thread(target=self._serve, args=(conn,), daemon=True)
            self._threads.append(t)
            t.start()

    def _serve(self, conn: socket.socket) -> None:
        conn.settimeout(0.05)
        buf = b""
        with conn:
            while not self._stop.is_set():
                try:
                    chunk = conn.recv(1024)
                except TimeoutError:
                    continue
                if not chunk:
                    return
                buf += chunk
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    reply = self._handle(line.decode("ascii").strip())
                    if reply is not None and not self.mute:
                        conn.sendall(reply)

    def _handle(self, line: str) -> bytes | None:
        self.log.append(line)
        words = line.split()
        with self._lock:
            now = time.monotonic()
            self._advance(now)
            if len(words) >= 3 and words[0] == "SET" and len(words) % 2 == 1:
                regs = {words[i]: int(words[i + 1]) for i in range(1, len(words), 2)}
                if not set(regs) <= set(self._reg):
                    return b"?"
                self._pending.append((now + self.command_delay, regs))
                return b"ack"
            if len(words) == 2 and words[0] == "GET":
                name = words[1]
                if name not in self._reg and name not in ("STA", "PRE", "OBJ", "FLT"):
                    return b"?"
                value = "?" if self.estop else str(self._get(name))
                return f"{name} {value}".encode() + (b"\n" if self.get_newline else b"")
            return b"?"


class ScriptedServer:
    """A TCP server that answers each received line with the next canned reply (None: stay silent)."""

    def __init__(self, replies: list[bytes | None]) -> None:
        self.replies = list(replies)
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port = self._server.getsockname()[1]
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        self._server.settimeout(5)
        try:
            conn, _ = self._server.accept()
        except TimeoutError:
            return
        with conn:
            conn.settimeout(5)
            buf = b""
            while self.replies:
                try:
                    chunk = conn.recv(1024)
                except (TimeoutError, OSError):
                    return
                if not chunk:
                    return
                buf += chunk
                while b"\n" in buf and self.replies:
                    _, buf = buf.split(b"\n", 1)
                    r = self.replies.pop(0)
                    if r is not None:
                        conn.sendall(r)

    def close(self) -> None:
        self._server.close()
        self._thread.join(timeout=6)


@pytest.fixture
def emulator():
    emus: list[URCapEmulator] = []

    def make(**kw) -> URCapEmulator:
        emus.append(URCapEmulator(**kw))
        return emus[-1]

    yield make
    for e in emus:
        e.close()


def _gripper(emu: URCapEmulator, **kw) -> Robotiq2F85:
    cfg = Robotiq2F85Config(host="127.0.0.1", port=emu.port, reply_timeout=kw.pop("reply_timeout", 0.5), **kw)
    g = Robotiq2F85(cfg)
    g.connect()
    return g


def test_robotiq_activates_then_closes_and_opens_through_the_full_stroke_at_the_commanded_speed(emulator):
    emu = emulator(activation_time=0.1, command_delay=0.01)
    g = _gripper(emu)
    assert isinstance(g, Gripper)
    assert not g.is_active
    t0 = time.monotonic()
    g.activate()
    assert g.is_active and time.monotonic() - t0 >= 0.1
    assert g.width() == pytest.approx(STROKE)

    t0 = time.monotonic()
    g.close()
    dt = time.monotonic() - t0
    expect = 0.01 + STROKE / 0.150  # command cycle + 85 mm at 150 mm/s
    assert expect - 0.005 <= dt <= expect + 0.5  # loose: a loaded machine wakes late
    assert g.width() == pytest.approx(0.0, abs=1e-9)
    assert g.object_status() == ObjectStatus.AT_DEST
    assert not g.is_holding()
    g.open()
    assert g.width() == pytest.approx(STROKE)
    assert "SET POS 255 SPE 255 FOR 95 GTO 1" in emu.log  # defaults: 150 mm/s -> 255, 100 N -> 80/215*255
    g.disconnect()
    assert not g.is_connected


def test_robotiq_stops_on_an_object_and_reports_holding_and_its_width(emulator):
    emu = emulator(object_width=0.040)
    g = _gripper(emu)
    g.activate()
    t0 = time.monotonic()
    g.close()
    expect = 0.01 + 0.045 / 0.150  # 45 mm of travel at 150 mm/s
    assert expect - 0.005 <= time.monotonic() - t0 <= expect + 0.5  # loose: a loaded machine wakes late
    assert g.is_holding()
    assert g.object_status() == ObjectStatus.STOPPED_INNER_OBJECT
    assert g.width() == pytest.approx(0.040, abs=STROKE / 255)  # one count of resolution
    g.close()  # closing again on the held object returns at once, still holding
    assert g.is_holding()
    g.open()
    assert not g.is_holding() and g.width() == pytest.approx(STROKE)


def test_robotiq_speed_register_maps_onto_20_to_150_mm_per_s(emulator):
    emu = emulator()
    g = _gripper(emu, speed=0.020)
    g.activate()
    assert g.config.speed_count == 0 and speed_to_count(0.150) == 255
    assert count_to_speed(128) == pytest.approx(0.020 + 0.130 * 128 / 255)
    t0 = time.monotonic()
    status = g.move(30)  # 30 counts = 10 mm at 20 mm/s
    assert status == ObjectStatus.AT_DEST
    expect = 0.01 + 30 / COUNTS_PER_M / 0.020
    assert expect - 0.005 <= time.monotonic() - t0 <= expect + 0.5  # loose: a loaded machine wakes late
    assert g.position() == 30


def test_robotiq_non_blocking_open_returns_at_once_and_the_latency_is_measurable(emulator):
    # a long command delay, so that "returns before the fingers move" holds with a loaded machine's margins
    emu = emulator(object_width=0.030, command_delay=0.5)
    g = _gripper(emu, command_latency=0.5, release_clearance=0.005)
    g.activate()
    g.close()
    n = len(emu.log)
    t0 = time.monotonic()
    g.open(blocking=False)
    assert emu.log[n:] == ["SET POS 0 SPE 255 FOR 95 GTO 1"]  # a release is one SET round trip
    w = g.width()
    assert time.monotonic() - t0 < 0.5  # one SET and one GET round trip, before the fingers move
    assert w == pytest.approx(0.030, abs=STROKE / 255)
    while g.width() < STROKE - 1e-3:
        time.sleep(0.005)
    expected = 0.5 + 0.005 / 0.150
    assert g.actuation_latency == pytest.approx(expected)
    measured = g.measure_actuation_latency(repeats=3)
    assert expected - 0.003 <= measured <= expected + 0.1  # to full open would be ~0.9 s
    assert Robotiq2F85(Robotiq2F85Config("robot", actuation_latency=0.07)).actuation_latency == 0.07


def test_robotiq_parses_get_replies_with_or_without_a_line_end(emulator):
    g = _gripper(emulator(get_newline=False))
    g.activate()
    g.move(51)
    assert g.position() == 51
    assert g.width() == pytest.approx(STROKE * (1 - 51 / 255))


def test_robotiq_refuses_to_move_before_activation(emulator):
    g = _gripper(emulator())
    with pytest.raises(GripperError, match=r"not active \(STA 0\); call activate\(\)"):
        g.close()


def test_robotiq_motion_timeout_names_the_limit(emulator):
    g = _gripper(emulator(), speed=0.020, motion_timeout=0.2)
    g.activate()
    with pytest.raises(GripperError, match=r"still moving to 255 after 0.2 s"):
        g.close()  # 85 mm at 20 mm/s takes 4.25 s


def test_robotiq_without_a_connection_raises_not_connected(emulator):
    g = Robotiq2F85(Robotiq2F85Config(host="127.0.0.1", port=emulator().port))
    with pytest.raises(NotConnected, match="call connect"):
        g.open()
    s = socket.create_server(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    with pytest.raises(NotConnected, match=rf"127.0.0.1:{port} refused"):
        Robotiq2F85(Robotiq2F85Config(host="127.0.0.1", port=port, connect_timeout=0.5)).connect()


def test_robotiq_reply_timeout_closes_the_connection_with_a_clear_error(emulator):
    emu = emulator()
    g = _gripper(emu, reply_timeout=0.2)
    g.activate()
    emu.mute = True
    t0 = time.monotonic()
    with pytest.raises(GripperError, match=r"did not reply to 'GET STA' within 0.2 s.*call connect\(\) again"):
        g.close()
    assert 0.2 <= time.monotonic() - t0 < 1.5  # the 0.2 s timeout, not the 3 s motion timeout
    assert not g.is_connected
    with pytest.raises(NotConnected):
        g.width()
    emu.mute = False
    g.connect()
    assert g.is_active  # the gripper kept its state


def test_robotiq_silent_server_is_not_the_urcap():
    srv = ScriptedServer([None])
    try:
        g = Robotiq2F85(Robotiq2F85Config(host="127.0.0.1", port=srv.port, reply_timeout=0.2))
        with pytest.raises(NotConnected, match="not the Robotiq URCap"):
            g.connect()
    finally:
        srv.close()


@pytest.mark.parametrize("replies, call, match", [
    ([b"STA 3\n", b"nak"], lambda g: g.set(GTO=1), r"answered b'nak' to 'SET GTO 1' instead of b'ack'"),
    ([b"STA 3\n", b"OBJ 3\n"], lambda g: g.get("POS"), r"answered b'OBJ 3' to 'GET POS', expected b'POS <value>'"),
    ([b"STA 3\n", b"POS 1x\n"], lambda g: g.get("POS"), r"b'1x' is not an integer"),
    ([b"STA 3\n", b"POS 12\nPOS 13\n"], lambda g: g.get("POS"), r"extra bytes"),
])
def test_robotiq_bad_replies_raise_gripper_error_naming_the_reply(replies, call, match):
    srv = ScriptedServer(replies)
    try:
        g = Robotiq2F85(Robotiq2F85Config(host="127.0.0.1", port=srv.port, reply_timeout=0.3))
        g.connect()
        with pytest.raises(GripperError, match=match):
            call(g)
        assert not g.is_connected
    finally:
        srv.close()


def test_robotiq_question_mark_values_mean_the_gripper_cannot_report(emulator):
    emu = emulator()
    g = _gripper(emu)
    emu.estop = True
    with pytest.raises(GripperError, match=r"cannot report POS in its current state \(reply b'POS \?'\)"):
        g.width()


def test_robotiq_rejects_out_of_range_registers_before_sending(emulator):
    emu = emulator()
    g = _gripper(emu)
    g.activate()
    n = len(emu.log)
    with pytest.raises(GripperError, match=r"position = 256 is outside \[0, 255\]"):
        g.move(256)
    with pytest.raises(GripperError, match=r"unknown Robotiq variable 'XYZ'"):
        g.set(XYZ=1)
    assert len(emu.log) == n


@pytest.mark.parametrize("kwargs, match", [
    ({"speed": 0.2}, r"speed = 0.2 m/s is outside \[0.02, 0.15\] m/s"),
    ({"force": 10.0}, r"force = 10.0 N is outside \[20.0, 235.0\] N"),
    ({"port": 0}, r"port = 0 is outside \[1, 65535\]"),
    ({"reply_timeout": 0.0}, r"reply_timeout must be a finite number > 0 s, got 0.0"),
    ({"closed_count": 10, "open_count": 10}, r"closed_count \(10\) must be > open_count \(10\)"),
    ({"closed_count": 300}, r"closed_count = 300 is outside \[0, 255\]"),
    ({"host": ""}, r"host must be a non-empty string"),
    ({"speed": float("nan")}, r"speed = nan m/s"),
])
def test_robotiq_config_validation_names_the_value_and_the_limit(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Robotiq2F85Config(**{"host": "robot", **kwargs})


def test_robotiq_calibrated_counts_change_the_width_map():
    g = Robotiq2F85(Robotiq2F85Config("robot", open_count=3, closed_count=228))
    assert g.count_to_width(3) == pytest.approx(STROKE)
    assert g.count_to_width(228) == pytest.approx(0.0)
    assert g.count_to_width(240) == 0.0  # clamped
    assert g.count_to_width(115.5) == pytest.approx(STROKE / 2)


# ----------------------------------------------------------------------------------------------------
# OnRobot RG2
# ----------------------------------------------------------------------------------------------------


class RG2Model:
    """Finger width over time: moves at ``speed`` towards the commanded width after ``delay``, stops on an
    object of ``object_width``."""

    def __init__(self, width: float = 0.100, speed: float = 0.5, delay: float = 0.01,
                 object_width: float | None = None) -> None:
        self.speed, self.delay, self.object_width = speed, delay, object_width
        self._w0, self._target, self._t0 = width, width, -math.inf

    def command(self, target: float) -> None:
        self._w0, self._t0 = self.width(), time.monotonic() + self.delay
        self._target = target
        if self.object_width is not None and target < self.object_width <= self._w0 + 1e-12:
            self._target = self.object_width

    def width(self) -> float:
        dt = max(0.0, time.monotonic() - self._t0)
        step = self.speed * dt
        if abs(self._target - self._w0) <= step:
            return self._target
        return self._w0 + math.copysign(step, self._target - self._w0)

    def voltage(self) -> float:
        return voltage_from_width(self.width())


class FakeURRobot:
    """Records ur_rtde-style calls; drives an RG2Model from them (tool DO0 high = grip preset)."""

    def __init__(self, model: RG2Model | None = None, grip_width: float = 0.0, release_width: float = 0.100,
                 accept: bool = True) -> None:
        self.calls: list[tuple] = []
        self.model, self.grip_width, self.release_width, self.accept = model, grip_width, release_width, accept
        self.tool_do = [False, False]

    def sendCustomScriptFunction(self, name: str, script: str) -> bool:
        self.calls.append(("sendCustomScriptFunction", name, script))
        m = re.search(r"rg_grip\(([\d.]+), ([\d.]+),", script)
        if self.model is not None and m:
            self.model.command(float(m.group(1)) * 1e-3)
        return self.accept

    def setToolDigitalOut(self, output_id: int, signal_level: bool) -> bool:
        self.calls.append(("setToolDigitalOut", output_id, signal_level))
        self.tool_do[output_id] = signal_level
        if self.model is not None:
            self.model.command(self.grip_width if self.tool_do[0] else self.release_width)
        return self.accept


# URScript, as far as these commands use it: one call per line, numeric / boolean / keyword arguments.
_NUM = r"-?\d+(?:\.\d+)?"
_ARG = rf"(?:{_NUM}|True|False|[a-z_]\w*={_NUM}|[a-z_]\w*=(?:True|False))"
_URSCRIPT_CALL = re.compile(rf"^[a-z_]\w*\(\s*(?:{_ARG}(?:\s*,\s*{_ARG})*)?\s*\)$")


def assert_valid_urscript_lines(script: str) -> None:
    assert script.endswith("\n"), "ur_rtde needs every line newline-terminated"
    for line in script.splitlines():
        assert _URSCRIPT_CALL.match(line.strip()), f"not a URScript call: {line!r}"
        assert "None" not in line and "'" not in line


def test_rg2_urscript_mode_sends_the_urcap_rg_grip_call():
    robot = FakeURRobot()
    g = RG2(robot, RG2Config(mode="urscript", open_width=0.085, close_width=0.0, force=25.0))
    assert isinstance(g, Gripper)
    g.close()
    g.open(blocking=False)
    g.grip(0.0425, 12.5)
    assert robot.calls == [
        ("sendCustomScriptFunction", "rg2_grip",
         "rg_grip(0.0, 25.0, tool_index=0, blocking=True, depth_comp=False, popupmsg=False)\n"),
        ("sendCustomScriptFunction", "rg2_grip",
         "rg_grip(85.0, 25.0, tool_index=0, blocking=False, depth_comp=False, popupmsg=False)\n"),
        ("sendCustomScriptFunction", "rg2_grip",
         "rg_grip(42.5, 12.5, tool_index=0, blocking=True, depth_comp=False, popupmsg=False)\n"),
    ]
    for _, _, script in robot.calls:
        assert_valid_urscript_lines(script)


def test_rg2_urscript_preamble_goes_first_and_tool_index_is_passed():
    robot = FakeURRobot()
    pre = "textmsg(1)"
    g = RG2(robot, RG2Config(mode="urscript", tool_index=1, preamble=pre, script_function_name="grip_now"))
    g.close()
    assert robot.calls[0][1] == "grip_now"
    assert robot.calls[0][2] == ("textmsg(1)\nrg_grip(0.0, 40.0, tool_index=1, blocking=True, depth_comp=False, "
                                 "popupmsg=False)\n")
    assert_valid_urscript_lines(robot.calls[0][2])


@pytest.mark.parametrize("width, force, match", [
    (0.111, 20.0, r"RG2 width 111.0 mm is outside \[0, 110\] mm"),
    (-0.001, 20.0, r"RG2 width -1.0 mm is outside \[0, 110\] mm"),
    (float("nan"), 20.0, r"RG2 width nan is outside"),
    (0.05, 2.0, r"RG2 force 2.0 N is outside \[3, 40\] N"),
    (0.05, 41.0, r"RG2 force 41.0 N is outside \[3, 40\] N"),
    (0.05, float("inf"), r"RG2 force inf N"),
])
def test_rg2_rejects_widths_and_forces_beyond_the_limits_before_sending(width, force, match):
    robot = FakeURRobot()
    g = RG2(robot, RG2Config(mode="urscript"))
    with pytest.raises(CommandRejected, match=match):
        g.grip(width, force)
    with pytest.raises(CommandRejected, match=match):
        rg_grip_script(width, force)
    assert robot.calls == []


def test_rg2_a_refused_script_raises_gripper_error():
    g = RG2(FakeURRobot(accept=False), RG2Config(mode="urscript"))
    with pytest.raises(GripperError, match=r"robot refused the RG2 script rg2_grip\(\) \(rg_grip to 0.0 mm"):
        g.close()


def test_rg2_tool_io_single_line_grips_on_do0_high_and_releases_low():
    robot = FakeURRobot()
    g = RG2(robot, RG2Config(mode="tool_io", command_latency=0.0))
    g.close(blocking=False)
    g.open(blocking=False)
    assert robot.calls == [("setToolDigitalOut", 0, True), ("setToolDigitalOut", 0, False)]
    with pytest.raises(CommandRejected, match="needs mode='urscript'"):
        g.grip(0.05)


def test_rg2_tool_io_two_lines_never_drive_both_high():
    robot = FakeURRobot()
    g = RG2(robot, RG2Config(mode="tool_io", grip_output=0, release_output=1, command_latency=0.0))
    g.close(blocking=False)
    g.open(blocking=False)
    assert robot.calls == [
        ("setToolDigitalOut", 1, False), ("setToolDigitalOut", 0, True),
        ("setToolDigitalOut", 0, False), ("setToolDigitalOut", 1, True),
    ]


def test_rg2_tool_io_blocks_until_the_analog_width_settles_and_detects_a_held_object():
    model = RG2Model(width=0.100, speed=0.5, delay=0.01, object_width=0.035)
    robot = FakeURRobot(model)
    g = RG2(robot, RG2Config(mode="tool_io", command_latency=0.01, settle_time=0.03), width_voltage=model.voltage)
    t0 = time.monotonic()
    g.close()
    dt = time.monotonic() - t0
    travel = (0.100 - 0.035) / 0.5
    assert 0.01 + travel + 0.03 <= dt <= 0.01 + travel + 0.03 + 0.5
    assert g.width() == pytest.approx(0.035, abs=1e-6)
    assert g.is_holding()
    g.open()
    assert g.width() == pytest.approx(0.100, abs=1e-6)
    assert not g.is_holding()
    model.object_width = None
    g.close()
    assert g.width() == pytest.approx(0.0, abs=1e-6) and not g.is_holding()


def test_rg2_grip_detected_signal_takes_precedence():
    detected = [True]
    g = RG2(FakeURRobot(), RG2Config(mode="tool_io", command_latency=0.0),
            grip_detected=lambda: detected[0])
    assert not g.is_holding()  # nothing commanded yet
    g.close(blocking=False)
    assert g.is_holding()
    detected[0] = False
    assert not g.is_holding()


def test_rg2_width_scaling_is_the_urcaps_formula():
    # The URCap 1.9 preamble: zwidth = 5 + 110 sin((V - 0.026)/2.976 * pi/2 - 5 deg), minus 9.2 mm.
    v = 1.5
    zangle = (v - 0.026) / 2.9760034 * 1.57079633 - 0.08726646
    assert width_from_voltage(v) == pytest.approx((5.0 + 110 * math.sin(zangle) - 9.2) * 1e-3, abs=1e-9)
    assert width_from_voltage(0.26) == pytest.approx(0.0, abs=5e-4)  # the earlier cell's "closed" threshold
    for w in (0.0, 0.035, 0.100, 0.105):
        assert width_from_voltage(voltage_from_width(w)) == pytest.approx(w, abs=1e-12)
    assert width_from_voltage(3.2) == pytest.approx((115.0 - 9.2) * 1e-3)  # saturates at the top
    with pytest.raises(ValueError, match="outside what the RG2 analog signal encodes"):
        voltage_from_width(0.2)


def test_rg2_feedback_errors_are_clear():
    g = RG2(FakeURRobot(), RG2Config())
    with pytest.raises(GripperError, match="width feedback is not configured"):
        g.width()
    g = RG2(FakeURRobot(), RG2Config(), width_voltage=lambda: float("nan"))
    with pytest.raises(GripperError, match=r"width signal nan V is not a plausible"):
        g.width()
    with pytest.raises(TypeError, match=r"needs a robot with sendCustomScriptFunction\(\)"):
        RG2(object(), RG2Config(mode="urscript"))
    with pytest.raises(GripperError, match=r"refused setToolDigitalOut\(0, True\)"):
        RG2(FakeURRobot(accept=False), RG2Config(command_latency=0.0)).close(blocking=False)


def test_rg2_latency_estimate_and_override():
    assert RG2(FakeURRobot(), RG2Config(mode="tool_io")).actuation_latency == pytest.approx(0.01 + 0.005 / 0.127)
    assert RG2(FakeURRobot(), RG2Config(mode="urscript")).actuation_latency == pytest.approx(0.3 + 0.005 / 0.127)
    assert RG2(FakeURRobot(), RG2Config(actuation_latency=0.045)).actuation_latency == 0.045


@pytest.mark.parametrize("kwargs, match", [
    ({"mode": "modbus"}, r"mode = 'modbus'; expected one of \('urscript', 'tool_io'\)"),
    ({"open_width": 0.12}, r"open_width: RG2 width 120.0 mm is outside \[0, 110\] mm"),
    ({"open_width": 0.02, "close_width": 0.03}, r"open_width \(20.0 mm\) must be > close_width \(30.0 mm\)"),
    ({"force": 50.0}, r"force: RG2 force 50.0 N is outside \[3, 40\] N"),
    ({"grip_output": 2}, r"grip_output = 2 is outside \[0, 1\]"),
    ({"release_output": 0}, r"release_output = 0 must be 0 or 1 and differ from grip_output \(0\)"),
    ({"script_function_name": "rg grip"}, r"not a valid URScript identifier"),
    ({"command_latency": -0.1}, r"command_latency = -0.1 s is outside \[0, 5\] s"),
])
def test_rg2_config_validation_names_the_value_and_the_limit(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RG2Config(**kwargs)
