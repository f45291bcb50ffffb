"""The RTDE server (port 30004): one session per client, speaking ``drivers.ursim.protocol``.

A session answers the client's requests on its own thread; the control loop calls ``publish`` once per
period, which sends each set-up output recipe at its frequency (a divisor of the controller rate) once the
client has sent 'S'. Output and input recipes are numbered from 1 per client, in the order they are set up
(ur_rtde relies on this). A client that stops reading loses data packages and, past a limit, its connection.
"""

from __future__ import annotations

import contextlib
import logging
import select
import socket
import struct
import threading
from dataclasses import dataclass

from drivers.ursim import protocol as P
from drivers.ursim.controller import Controller
from drivers.ursim.state import Snapshot, getter
from drivers.ursim.variables import input_type, output_type

log = logging.getLogger("drivers.ursim.rtde")

_QUICKACK = getattr(socket, "TCP_QUICKACK", None)
MAX_BACKLOG = 1 << 20  # bytes of unsent data packages before the client is dropped


@dataclass
class OutputRecipe:
    recipe: P.Recipe
    getters: tuple
    divisor: int  # send every ``divisor`` periods


class RTDESession:
    """One RTDE client connection."""

    def __init__(self, sock: socket.socket, controller: Controller, peer: str = "") -> None:
        self.sock = sock
        self.controller = controller
        self.peer = peer
        self.protocol_version = 1
        self.outputs: list[OutputRecipe] = []
        self.inputs: dict[int, P.Recipe] = {}
        self.started = False
        self._send_lock = threading.Lock()
        self._recv_lock = threading.Lock()  # held while reading and handling; see pump()
        self._buf = bytearray()
        self._backlog = bytearray()
        self._closed = False
        self._eof = False

    # --- sending -----------------------------------------------------------------------------------
    def _reply(self, data: bytes) -> None:
        with self._send_lock:
            if self._closed:
                return
            try:
                if self._backlog:
                    self.sock.sendall(bytes(self._backlog))
                    self._backlog.clear()
                self.sock.sendall(data)
            except OSError:
                self.close()

    def publish(self, snapshot: Snapshot, tick: int) -> None:
        """Send the data packages due this period (control loop thread; never blocks)."""
        if not self.started or self._closed:
            return
        for out in self.outputs:
            if tick % out.divisor:
                continue
            data = out.recipe.pack_data([g(snapshot) for g in out.getters])
            with self._send_lock:
                if not self.started:  # paused between two recipes: nothing may follow the pause's reply
                    return
                try:
                    if self._backlog:
                        n = self.sock.send(bytes(self._backlog), socket.MSG_DONTWAIT)
                        del self._backlog[:n]
                    if self._backlog:
                        self._backlog += data
                    else:
                        n = self.sock.send(data, socket.MSG_DONTWAIT)
                        self._backlog += data[n:]
                except BlockingIOError:
                    self._backlog += data
                except OSError:
                    self._closed = True
                    return
                if len(self._backlog) > MAX_BACKLOG:
                    log.warning("RTDE client %s does not read its data; dropping it", self.peer)
                    self._closed = True
                    try:
                        self.sock.shutdown(socket.SHUT_RDWR)
                    except OSError:
                        pass

    def send_text(self, message: str, level: int = P.MESSAGE_INFO) -> None:
        """An 'M' packet (protocol v2 layout)."""
        if self.protocol_version >= 2:
            self._reply(P.text_message(message, "URControl", level))

    # --- receiving ---------------------------------------------------------------------------------
    def serve(self) -> None:
        """Handle the client until it disconnects (own thread)."""
        self.controller.add_publisher(self)
        try:
            while not (self._closed or self._eof):
                try:
                    readable, _, _ = select.select([self.sock], [], [], 0.5)
                except (OSError, ValueError):
                    break
                if readable:
                    with self._recv_lock:
                        self._drain()
        except P.ProtocolError as e:
            log.warning("RTDE client %s: %s; closing", self.peer, e)
        finally:
            self.controller.remove_publisher(self)
            self.close()

    def pump(self) -> None:
        """Handle now whatever the client has already sent (control loop thread, before it starts a program).

        A client sends its last register writes over RTDE, then a script over the script port; on a real
        controller the writes take effect within a cycle, long before the script is parsed. Here two threads
        read the two sockets, so the script's can win: pumping first keeps the client's order."""
        if self._closed:
            return
        with self._recv_lock:
            try:
                self._drain()
            except P.ProtocolError as e:
                log.warning("RTDE client %s: %s; closing", self.peer, e)
                self._closed = True
                with contextlib.suppress(OSError):
                    self.sock.shutdown(socket.SHUT_RDWR)

    def _drain(self) -> None:
        """Read everything the socket holds without blocking and handle the complete packets (under
        ``_recv_lock``)."""
        while not self._closed:
            try:
                data = self.sock.recv(65536, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._eof = True
                break
            if not data:
                self._eof = True
                break
            self._quickack()
            self._buf += data
            for ptype, payload in P.split_packets(self._buf):
                self._handle(ptype, payload)

    def _quickack(self) -> None:
        """ACK at once (Linux re-enables delayed ACKs after each read). ur_rtde's clients leave Nagle's
        algorithm on, so a client with no output recipe (RTDEIOInterface: nothing comes back to carry the
        ACK) would otherwise see its second of two quick commands held ~40 ms for the delayed ACK."""
        if _QUICKACK is not None:
            with contextlib.suppress(OSError):
                self.sock.setsockopt(socket.IPPROTO_TCP, _QUICKACK, 1)

    def close(self) -> None:
        self._closed = True
        try:
            self.sock.close()
        except OSError:
            pass

    def _handle(self, ptype: int, payload: bytes) -> None:
        if ptype == P.DATA_PACKAGE:
            if not payload:
                raise P.ProtocolError("empty data package")
            recipe = self.inputs.get(payload[0])
            if recipe is None:
                log.warning("RTDE client %s: data package for unknown input recipe %d", self.peer, payload[0])
                return
            self.controller.write_inputs(recipe.unpack_data(payload))
        elif ptype == P.REQUEST_PROTOCOL_VERSION:
            (version,) = struct.unpack_from(">H", payload)
            ok = version in P.PROTOCOL_VERSIONS
            if ok:
                self.protocol_version = version
            self._reply(P.pack(ptype, bytes([ok])))
        elif ptype == P.GET_URCONTROL_VERSION:
            self._reply(P.pack(ptype, struct.pack(">IIII", *self.controller.config.controller_version)))
        elif ptype == P.CONTROL_PACKAGE_SETUP_OUTPUTS:
            self._setup_outputs(payload)
        elif ptype == P.CONTROL_PACKAGE_SETUP_INPUTS:
            self._setup_inputs(payload)
        elif ptype == P.CONTROL_PACKAGE_START:
            self.started = True
            self._reply(P.pack(ptype, b"\x01"))
        elif ptype == P.CONTROL_PACKAGE_PAUSE:
            with self._send_lock:  # no data package is being sent while the flag drops
                self.started = False
            self._reply(P.pack(ptype, b"\x01"))
        elif ptype == P.TEXT_MESSAGE:
            if self.protocol_version >= 2:
                msg, src, level = P.parse_text_message(payload)
                self.controller.note(f"RTDE client {self.peer} says ({src}, level {level}): {msg}")
        else:
            log.warning("RTDE client %s: unknown packet type %d ignored", self.peer, ptype)

    def _setup_outputs(self, payload: bytes) -> None:
        freq, names = P.parse_output_setup(payload, self.protocol_version)
        types = tuple(output_type(n) or P.NOT_FOUND for n in names)
        rate = 1.0 / self.controller.period
        ok = bool(names) and P.NOT_FOUND not in types and (self.protocol_version < 2 or 0 < freq <= rate + 1e-9)
        if not ok:
            bad = [n for n, t in zip(names, types, strict=True) if t == P.NOT_FOUND]
            log.warning("RTDE client %s: output recipe refused (frequency %s Hz, unknown %s)", self.peer, freq, bad)
            self._reply(P.output_setup_reply(P.Recipe(0, tuple(names), types, freq)))
            return
        recipe = P.Recipe(len(self.outputs) + 1, tuple(names), types, freq)
        divisor = max(1, round(rate / freq)) if freq > 0 else 1
        self.outputs.append(OutputRecipe(recipe, tuple(getter(n) for n in names), divisor))
        self._reply(P.output_setup_reply(recipe))

    def _setup_inputs(self, payload: bytes) -> None:
        names = P.parse_names(payload)
        types = tuple(input_type(n) or P.NOT_FOUND for n in names)
        if not names or P.NOT_FOUND in types:
            bad = [n for n, t in zip(names, types, strict=True) if t == P.NOT_FOUND]
            log.warning("RTDE client %s: input recipe refused (unknown %s)", self.peer, bad)
            self._reply(P.input_setup_reply(P.Recipe(0, tuple(names), types)))
            return
        recipe = P.Recipe(len(self.inputs) + 1, tuple(names), types)
        self.inputs[recipe.recipe_id] = recipe
        self._reply(P.input_setup_reply(recipe))
