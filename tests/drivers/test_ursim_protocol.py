"""The UR controller emulator at the wire level: RTDE packets, recipes, data packages, the control-script
register handshake, the dashboard. A raw-socket client here; the real ur_rtde client is in
``test_robot_contract.py``."""

from __future__ import annotations

import contextlib
import itertools
import socket
import struct
import time

import pytest

from drivers.ursim import protocol as P
from drivers.ursim.control_script import Cmd
from drivers.ursim.process import emulator_process, free_loopback_host
from drivers.ursim.programs import ProgramSplitter
from tossingbot.cell.sim_spec import SIM_ROBOT_FACTORY

# ---------------------------------------------------------------------------------------------------- pure


def test_packets_split_across_reads_are_reassembled():
    data = P.pack(P.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)) + P.pack(P.CONTROL_PACKAGE_START)
    buf = bytearray()
    got = []
    for i in range(len(data)):  # one byte at a time
        buf += data[i:i + 1]
        got += P.split_packets(buf)
    assert got == [(ord("V"), b"\x00\x02"), (ord("S"), b"")]
    assert not buf
    assert data[:3] == b"\x00\x05V"  # uint16 size (header included), uint8 type, big-endian


def test_recipe_names_ignore_the_trailing_comma_ur_rtde_sends():
    assert P.parse_names(b"timestamp,actual_q,") == ["timestamp", "actual_q"]


def test_recipe_packs_and_unpacks_every_kind_of_value():
    r = P.Recipe(3, ("a", "b", "c", "d", "e"), ("DOUBLE", "VECTOR6D", "INT32", "UINT32", "BOOL"))
    pkt = r.pack_data([1.5, [1, 2, 3, 4, 5, 6], -7, 8, True])
    (ptype, payload), = P.split_packets(bytearray(pkt))
    assert ptype == P.DATA_PACKAGE and payload[0] == 3
    assert len(payload) == 1 + 8 + 48 + 4 + 4 + 1
    assert r.unpack_data(payload) == {"a": 1.5, "b": [1, 2, 3, 4, 5, 6], "c": -7, "d": 8, "e": True}
    with pytest.raises(P.ProtocolError, match="expected"):
        r.unpack_data(payload[:-1])


def test_text_message_round_trip():
    (ptype, payload), = P.split_packets(bytearray(P.text_message("hello", "ursim", P.MESSAGE_WARNING)))
    assert ptype == P.TEXT_MESSAGE
    assert P.parse_text_message(payload) == ("hello", "ursim", P.MESSAGE_WARNING)


def test_programs_are_cut_at_their_column_zero_end():
    s = ProgramSplitter()
    text = "def rtde_control():\n  if x:\n    y()\n  end\nend\nset_tool_digital_out(0, True)\n"
    out = list(s.feed(text[:20])) + list(s.feed(text[20:]))
    assert [(p.kind, p.name) for p in out] == [("def", "rtde_control"), ("line", "set_tool_digital_out(0, True)")]
    assert out[0].text.endswith("  end\nend\n")


def test_the_emulator_has_no_robot_of_its_own_the_caller_names_the_factory(capsys):
    """drivers know no application: ``python -m drivers.ursim`` requires --robot-factory (or a callable)."""
    from drivers.ursim.__main__ import main

    with pytest.raises(SystemExit) as e:
        main(["--host", "127.0.0.2"])
    assert e.value.code == 2 and "--robot-factory" in capsys.readouterr().err
    with pytest.raises(SystemExit, match=r"--robot-factory must be module:function, got 'nocolon'"):
        main(["--robot-factory", "nocolon"])
    with pytest.raises(SystemExit, match=r"--robot-factory 'drivers.ursim:no_such_factory'"):
        main(["--robot-factory", "drivers.ursim:no_such_factory"])
    with pytest.raises(ValueError, match=r"robot_factory must be 'module:function', got 'nocolon'"):
        with emulator_process(robot_factory="nocolon"):
            pass
    with pytest.raises(TypeError, match="robot_factory"):
        with emulator_process():  # keyword-only and required
            pass
    assert SIM_ROBOT_FACTORY == "tossingbot.cell.sim_spec:build_sim_robot"


class _InlineController:
    """Stands in for the emulator's control loop: runs each scene call at once, on this thread."""

    def call(self, f, timeout=None):
        return f()


def test_the_sim_service_refills_and_judges_the_box_like_the_loops_sim_cell():
    """The sim service and ``SimCellIO`` share ``drivers.pybullet.bin``: same refill, same box-top rule."""
    import numpy as np

    from drivers.pybullet.bin import box_top, resting_box
    from drivers.ursim.sim_service import SimService
    from tossingbot.cell.config import load_cell
    from tossingbot.cell.sim_spec import build_sim_cell

    cell = load_cell()
    sim = build_sim_cell(seed=0)
    try:
        service = SimService(_InlineController(), sim, "127.0.0.1")
        assert service.handle({"op": "truth"})[0] == {"box": None, "rest_point": None, "object": None}
        assert service.handle({"op": "refill_if_empty", "objects": ["cube"], "n": 2})[0] == {"refilled": True}
        assert len(sim.objects) == 2
        assert service.handle({"op": "refill_if_empty", "objects": ["cube"], "n": 2})[0] == {"refilled": False}
        assert service.handle({"op": "refill_if_empty", "objects": ["ball"], "n": 1, "force": True})[0] == {
            "refilled": True}
        assert list(sim.objects.values()) == ["ball"]
        assert box_top(sim.spec) == float(cell.boxes.targets[0][2])  # the box openings: SimCellIO's top
        b = sim.spec.boxes[3]
        body = sim.add_object("cube", [b.x, b.y, sim.spec.table_height + 0.05])
        sim.robot.wait(0.5)
        service._held = body  # what note_grasp records when the fingers hold it
        truth = service.handle({"op": "truth"})[0]
        pos, _ = sim.object_pose(body)
        assert truth == {"box": 3, "rest_point": [float(v) for v in pos], "object": "cube"}
        top = box_top(sim.spec)
        assert resting_box(sim, [b.x, b.y, top - 1e-6]) == 3
        assert resting_box(sim, [b.x, b.y, top]) is None  # on the rim's height or above: in no box
        assert resting_box(sim, np.array([0.0, -0.5, -0.19])) is None  # in the bin
        # what a grasp went for: the object whose bounding box is nearest the grasp point, within AIM_RADIUS
        assert service.handle({"op": "grasp_object", "position": [b.x + 0.02, b.y, 0.0]})[0] == {"object": "cube"}
        assert service.handle({"op": "grasp_object", "position": [b.x + 0.5, b.y, 0.0]})[0] == {"object": None}
        for bad in ([b.x, b.y], [b.x, float("nan"), 0.0], "here", [True, 0, 0]):
            with pytest.raises(ValueError, match="must be \\[x, y, z\\], three finite numbers"):
                service.handle({"op": "grasp_object", "position": bad})
    finally:
        sim.close()


# ---------------------------------------------------------------------------------------------------- live


class RawRTDE:
    """A minimal RTDE client: send one request, read the reply."""

    def __init__(self, host: str, port: int = 30004) -> None:
        self.sock = socket.create_connection((host, port), timeout=5.0)
        self.buf = bytearray()
        self.pending: list[tuple[int, bytes]] = []  # parsed, not yet consumed

    def close(self) -> None:
        self.sock.close()

    def send(self, ptype: int, payload: bytes = b"") -> None:
        self.sock.sendall(P.pack(ptype, payload))

    def read(self, want: int | None = None, timeout: float = 2.0) -> tuple[int, bytes]:
        """The first unread packet of type ``want`` (any type if None); others stay queued."""
        t_end = time.monotonic() + timeout
        while True:
            self.pending += P.split_packets(self.buf)
            for i, (ptype, payload) in enumerate(self.pending):
                if want is None or ptype == want:
                    del self.pending[i]
                    return ptype, payload
            if time.monotonic() > t_end:
                raise TimeoutError(f"no packet of type {want} within {timeout} s")
            self.sock.settimeout(max(0.01, t_end - time.monotonic()))
            self.buf += self.sock.recv(65536)

    def request(self, ptype: int, payload: bytes = b"") -> bytes:
        self.send(ptype, payload)
        return self.read(ptype)[1]

    def negotiate(self) -> None:
        assert self.request(P.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)) == b"\x01"

    def setup_outputs(self, names: str, frequency: float = 500.0) -> tuple[int, list[str]]:
        reply = self.request(P.CONTROL_PACKAGE_SETUP_OUTPUTS, struct.pack(">d", frequency) + names.encode())
        return reply[0], reply[1:].decode().split(",")

    def setup_inputs(self, names: str) -> tuple[int, list[str]]:
        reply = self.request(P.CONTROL_PACKAGE_SETUP_INPUTS, names.encode())
        return reply[0], reply[1:].decode().split(",")

    def packages(self, recipe: P.Recipe, n: int) -> list[dict]:
        return [recipe.unpack_data(self.read(P.DATA_PACKAGE)[1]) for _ in range(n)]


def dashboard(host: str, *commands: str) -> list[str]:
    with socket.create_connection((host, 29999), timeout=5.0) as s:
        f = s.makefile("rwb")
        welcome = f.readline().decode().strip()
        out = [welcome]
        for c in commands:
            f.write((c + "\n").encode())
            f.flush()
            out.append(f.readline().decode().strip())
        return out


@pytest.fixture(scope="module")
def host():
    with emulator_process(robot_factory=SIM_ROBOT_FACTORY) as h:
        yield h


@pytest.fixture
def client(host):
    c = RawRTDE(host)
    yield c
    c.close()


def test_protocol_version_2_is_accepted_and_an_unknown_one_refused(client):
    assert client.request(P.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 7)) == b"\x00"
    client.negotiate()
    major, *_ = struct.unpack(">IIII", client.request(P.GET_URCONTROL_VERSION))
    assert major >= 5  # e-Series: ur_rtde then runs at 500 Hz


def test_output_recipe_setup_names_the_types_and_refuses_unknown_variables(client):
    client.negotiate()
    rid, types = client.setup_outputs("timestamp,actual_q,robot_mode,runtime_state,output_int_register_0,")
    assert rid == 1
    assert types == ["DOUBLE", "VECTOR6D", "INT32", "UINT32", "INT32"]
    rid, types = client.setup_outputs("timestamp,no_such_variable")
    assert rid == 0 and types == ["DOUBLE", "NOT_FOUND"]
    rid, _ = client.setup_outputs("timestamp", frequency=1000.0)  # beyond the controller's 500 Hz
    assert rid == 0


def test_input_recipes_are_numbered_from_one_apart_from_outputs(client):
    client.negotiate()
    assert client.setup_outputs("timestamp")[0] == 1
    assert client.setup_inputs("input_int_register_0,")[0] == 1
    rid, types = client.setup_inputs("input_int_register_0,input_double_register_3,standard_digital_output_mask")
    assert rid == 2 and types == ["INT32", "DOUBLE", "UINT8"]
    assert client.setup_inputs("actual_q")[0] == 0  # outputs are not writable


def test_data_packages_stream_every_period_after_start_and_stop_after_pause(client):
    client.negotiate()
    names = ("timestamp", "actual_q", "actual_TCP_pose", "robot_status_bits", "safety_status_bits")
    rid, types = client.setup_outputs(",".join(names))
    recipe = P.Recipe(rid, names, tuple(types))
    fast_id, fast_types = client.setup_outputs("timestamp", frequency=250.0)
    fast = P.Recipe(fast_id, ("timestamp",), tuple(fast_types))
    assert client.request(P.CONTROL_PACKAGE_START) == b"\x01"
    pkgs = []
    t_end = time.monotonic() + 2.0
    while len(pkgs) < 60 and time.monotonic() < t_end:
        _, payload = client.read(P.DATA_PACKAGE)
        pkgs.append((payload[0], payload))
    full = [recipe.unpack_data(p) for i, p in pkgs if i == recipe.recipe_id]
    slow = [fast.unpack_data(p) for i, p in pkgs if i == fast.recipe_id]
    stamps = [d["timestamp"] for d in full]
    assert len(full) >= 30
    assert all(b - a == pytest.approx(0.002, abs=1e-9) for a, b in itertools.pairwise(stamps))
    slow_stamps = [d["timestamp"] for d in slow]
    assert all(b - a == pytest.approx(0.004, abs=1e-9) for a, b in itertools.pairwise(slow_stamps))
    assert all(len(d["actual_q"]) == 6 and len(d["actual_TCP_pose"]) == 6 for d in full)
    assert full[-1]["robot_status_bits"] & 1  # powered on
    assert full[-1]["safety_status_bits"] == 1  # normal
    assert client.request(P.CONTROL_PACKAGE_PAUSE) == b"\x01"
    time.sleep(0.05)  # a package already on its way may still arrive; then nothing
    client.sock.setblocking(False)
    with contextlib.suppress(BlockingIOError):
        while client.sock.recv(65536):
            pass
    client.pending.clear()
    client.buf.clear()
    with pytest.raises(TimeoutError):
        client.read(P.DATA_PACKAGE, timeout=0.2)


def test_input_registers_written_by_a_client_are_read_back(client):
    client.negotiate()
    rid_in, types_in = client.setup_inputs("input_int_register_5,input_double_register_7")
    names = ("input_int_register_5", "input_double_register_7")
    rid_out, types_out = client.setup_outputs(",".join(names))
    out = P.Recipe(rid_out, names, tuple(types_out))
    client.request(P.CONTROL_PACKAGE_START)
    client.sock.sendall(P.Recipe(rid_in, names, tuple(types_in)).pack_data([42, 2.5]))
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:
        d = client.packages(out, 1)[0]
        if d["input_int_register_5"] == 42:
            break
    assert d == {"input_int_register_5": 42, "input_double_register_7": 2.5}


def test_a_custom_script_function_runs_and_the_control_script_comes_back(host):
    """ur_rtde's sendCustomScriptFunction (the RG2 URScript mode uses it): stop the control script, run
    ``def name(): ... end`` (which writes output_int_register_0 = 2 when done), re-upload the control script."""
    from drivers.ur.robot import URRobot

    robot = URRobot(host).connect()
    try:
        robot.sendCustomScriptFunction("io_test", "set_tool_digital_out(0, True)\nsleep(0.05)\n")
        assert robot.getToolDigitalOutState(0)
        assert robot.isProgramRunning()
        q = robot.getActualQ()
        robot.moveJ([q[0] + 0.02, *q[1:]])
    finally:
        robot.disconnect()


def test_control_script_register_handshake_moves_the_robot(host, client):
    """What ur_rtde does: upload 'def rtde_control()', wait for status 1, write a command and its arguments,
    wait for 2 (done), write 0, status goes back to 1."""
    client.negotiate()
    out_names = ("runtime_state", "output_int_register_0", "output_double_register_0", "actual_q",
                 "safety_status_bits")
    rid, types = client.setup_outputs(",".join(out_names))
    out = P.Recipe(rid, out_names, tuple(types))
    in_names = ("input_int_register_0", *(f"input_double_register_{i}" for i in range(8)), "input_int_register_1")
    cmd = P.Recipe(client.setup_inputs(",".join(in_names))[0], in_names, ("INT32", *["DOUBLE"] * 8, "INT32"))
    client.request(P.CONTROL_PACKAGE_START)

    def wait(pred, timeout=5.0):
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            d = client.packages(out, 1)[0]
            if pred(d):
                return d
        raise AssertionError(f"timed out; last state {d}")

    def write(c, doubles=(0.0,) * 8, flag=0):
        client.sock.sendall(cmd.pack_data([int(c), *doubles, flag]))

    write(Cmd.NO_CMD)
    with socket.create_connection((host, 30003)) as s:
        s.sendall(b"def rtde_control():\n    global reg_offset_int = # int register offset\n0\n"
                  b"    textmsg(\"stand-in\")\nend\n")
        d = wait(lambda d: d["runtime_state"] == 2 and d["output_int_register_0"] == 1)
    q = list(d["actual_q"])
    write(Cmd.GET_STEPTIME)  # a real-time command: answered, status stays 1
    d = wait(lambda d: d["output_double_register_0"] == pytest.approx(0.002))
    assert d["output_int_register_0"] == 1
    target = [q[0] + 0.05, *q[1:]]
    write(Cmd.MOVEJ, (*target, 1.0, 1.4), flag=0)  # synchronous moveJ
    d = wait(lambda d: d["output_int_register_0"] == 2)
    assert max(abs(a - b) for a, b in zip(d["actual_q"], target, strict=True)) < 1e-3
    write(Cmd.NO_CMD)
    wait(lambda d: d["output_int_register_0"] == 1)
    write(Cmd.PROTECTIVE_STOP)
    d = wait(lambda d: d["safety_status_bits"] & 4)  # bit 2: protective stopped
    assert d["runtime_state"] == 4  # the stop pauses the program
    assert dashboard(host, "unlock protective stop", "safetystatus")[1:] == [
        "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective stop "
        "before unlocking", "Safetystatus: PROTECTIVE_STOP"]


def test_dashboard_speaks_polyscope(host):
    welcome, running, mode, version, serial, remote, nonsense = dashboard(
        host, "running", "robotmode", "PolyscopeVersion", "get serial number", "is in remote control", "fly")
    assert welcome == "Connected: Universal Robots Dashboard Server"
    assert running in ("Program running: true", "Program running: false")
    assert mode == "Robotmode: RUNNING"
    assert version.startswith("URSoftware 5.")
    assert serial.isdigit()
    assert remote == "true"
    assert nonsense == "could not understand: 'fly'"


def test_an_emulator_that_cannot_bind_its_address_is_reported_at_once():
    """Another process holds the dashboard port: the emulator exits, and the error says so (no 60 s wait)."""
    host = free_loopback_host()
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 29999))
        s.listen()
        t0 = time.monotonic()
        with pytest.raises(RuntimeError, match=f"emulator on {host} exited with 1"):
            with emulator_process(host, robot_factory=SIM_ROBOT_FACTORY):
                pass
        assert time.monotonic() - t0 < 30


def test_a_drawn_address_taken_before_the_bind_is_replaced(monkeypatch):
    """Check-then-bind: another process takes a port of the drawn address before the emulator binds it."""
    import drivers.ursim.process as proc_mod

    busy = free_loopback_host()
    draws = iter([busy])
    real = proc_mod.free_loopback_host
    monkeypatch.setattr(proc_mod, "free_loopback_host", lambda: next(draws, None) or real())
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((busy, 30004))
        s.listen()
        with emulator_process(robot_factory=SIM_ROBOT_FACTORY) as h:
            with socket.create_connection((h, 29999), timeout=5) as c:
                assert c.recv(200).startswith(b"Connected")
            assert h != busy
