"""``serve``: the emulated controller's servers on one loopback address, around one backing robot."""

from __future__ import annotations

import logging
import signal
import socket
import threading
from collections.abc import Callable

from drivers.ursim.controller import Controller, EmulatorConfig
from drivers.ursim.dashboard import Dashboard
from drivers.ursim.rtde_server import RTDESession
from drivers.ursim.script_server import serve_script_client

log = logging.getLogger("drivers.ursim")


def _listen(host: str, port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        s.bind((host, port))
    except OSError as e:
        s.close()
        raise OSError(e.errno, f"ursim: cannot listen on {host}:{port}: {e.strerror}") from e
    s.listen(16)
    return s


def _accept_loop(server: socket.socket, handler: Callable[[socket.socket, str], None], name: str) -> None:
    while True:
        try:
            conn, addr = server.accept()
        except OSError:
            return  # closed
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        peer = f"{addr[0]}:{addr[1]}"
        log.debug("%s: connection from %s", name, peer)
        threading.Thread(target=handler, args=(conn, peer), name=f"{name}-{peer}", daemon=True).start()


class Emulator:
    """The controller loop plus its servers; ``start()`` returns once every socket listens."""

    def __init__(self, robot, host: str, *, rtde_port: int = 30004, dashboard_port: int = 29999,
                 script_ports: tuple[int, ...] = (30001, 30002, 30003), config: EmulatorConfig | None = None):
        self.host = host
        self.controller = Controller(robot, config)
        self.dashboard = Dashboard(self.controller)
        self._ports = {"rtde": (rtde_port,), "dashboard": (dashboard_port,), "script": tuple(script_ports)}
        self._servers: list[socket.socket] = []

    def start(self) -> None:
        handlers = {
            "rtde": lambda sock, peer: RTDESession(sock, self.controller, peer).serve(),
            "dashboard": self.dashboard.serve,
            "script": lambda sock, peer: serve_script_client(sock, self.controller, peer),
        }
        try:
            for name, ports in self._ports.items():
                for port in ports:
                    srv = _listen(self.host, port)
                    self._servers.append(srv)
                    threading.Thread(target=_accept_loop, args=(srv, handlers[name], f"{name}:{port}"),
                                     daemon=True).start()
        except OSError:
            self.close()
            raise
        self.controller.start()
        log.info("ursim listening on %s (rtde %s, dashboard %s, script %s), period %.4f s", self.host,
                 *(self._ports[k] for k in ("rtde", "dashboard", "script")), self.controller.period)

    def close(self) -> None:
        for s in self._servers:
            try:
                s.close()
            except OSError:
                pass
        self._servers.clear()
        self.controller.stop()


def serve(robot, host: str, *, rtde_port: int = 30004, dashboard_port: int = 29999, script_port: int = 30003,
          ready: Callable[[], None] | None = None, config: EmulatorConfig | None = None,
          sim_port: int | None = None) -> None:
    """Emulate a UR controller on ``host`` around ``robot`` until KeyboardInterrupt or SIGTERM.

    Serves RTDE on ``rtde_port``, the dashboard on ``dashboard_port`` and URScript on ``script_port`` (plus
    30001/30002 when ``script_port`` is the default 30003, as ur_rtde may use them). ``ready()`` is called
    once every socket listens. With ``sim_port`` and a backing robot whose cell (``robot.cell``) has cameras,
    the emulator-only sim service (``drivers.ursim.sim_service``: rendered frames, bin refills, simulator
    truth) listens there too. Run it in its own process: ur_rtde's constructors hold the GIL while they
    wait for the controller, so a client in the same process would starve it.
    """
    script_ports = (30001, 30002, script_port) if script_port == 30003 else (script_port,)
    emu = Emulator(robot, host, rtde_port=rtde_port, dashboard_port=dashboard_port, script_ports=script_ports,
                   config=config)
    stop = threading.Event()
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    emu.start()
    service = None
    cell = getattr(robot, "cell", None)
    if sim_port and getattr(cell, "cameras", None):
        from drivers.ursim.sim_service import SimService

        service = SimService(emu.controller, cell, host, sim_port)
        try:
            service.start()
        except OSError:
            emu.close()
            raise
    try:
        if ready is not None:
            ready()
        while not stop.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        if service is not None:
            service.close()
        emu.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
