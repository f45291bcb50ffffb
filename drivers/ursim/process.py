"""Start the emulator (``python -m drivers.ursim``) in a subprocess on a free loopback address.

    with emulator_process(robot_factory="tossingbot.cell.sim_spec:build_sim_robot") as host:  # e.g. "127.0.0.57"
        robot = URRobot(URRobotConfig(host=host)).connect()

The caller names the backing robot's factory (``module:function``, imported in the subprocess): the drivers
do not pick an application's simulated cell.

The emulator must run in its own process: ur_rtde's constructors hold the GIL while they wait for it.
"""

from __future__ import annotations

import contextlib
import os
import random
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator, Sequence

PORTS = (30004, 29999, 30001, 30002, 30003, 30020)  # 30020: the sim service


def _ports_free(host: str, ports: Sequence[int] = PORTS) -> bool:
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((host, port))
            except OSError:
                return False
    return True


def free_loopback_host(rng: random.Random | None = None, tries: int = 50) -> str:
    """A random 127.0.0.x (x in 10..250) whose emulator ports are all free."""
    rng = rng or random.Random()
    for _ in range(tries):
        host = f"127.0.0.{rng.randint(10, 250)}"
        if _ports_free(host):
            return host
    raise RuntimeError(f"no loopback address with ports {PORTS} free after {tries} tries")


def _start(host: str, robot_factory: str, extra_args: Sequence[str], timeout: float, log_level: str
           ) -> subprocess.Popen:
    """The emulator process on ``host``, once it says it is ready; RuntimeError (process stopped) otherwise."""
    cmd = [sys.executable, "-m", "drivers.ursim", "--host", host, "--robot-factory", robot_factory,
           "--log-level", log_level, *extra_args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=None, text=True, env=dict(os.environ))
    done = threading.Event()  # set when the emulator says it is ready, or closes its output (it exited)
    lines: list[str] = []

    def read() -> None:
        for line in proc.stdout:  # type: ignore[union-attr]
            lines.append(line)
            if line.startswith("ursim ready"):
                done.set()
        done.set()

    threading.Thread(target=read, daemon=True).start()
    if not done.wait(timeout) or not any(x.startswith("ursim ready") for x in lines):
        try:
            code = proc.wait(5.0) if done.is_set() else None  # it closed its output: collect its exit status
        except subprocess.TimeoutExpired:
            code = None
        _stop(proc)
        why = f"exited with {code}" if code is not None else f"not ready within {timeout} s"
        raise RuntimeError(f"the emulator on {host} {why}: {''.join(lines)[-2000:]}")
    return proc


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(5.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5.0)


@contextlib.contextmanager
def emulator_process(host: str | None = None, extra_args: Sequence[str] = (), *, robot_factory: str,
                     timeout: float = 60.0, log_level: str = "WARNING", tries: int = 3) -> Iterator[str]:
    """Run the emulator until the block ends; yields its host once every port listens.

    ``robot_factory`` (``module:function``, required) builds the backing robot in the subprocess
    (``python -m drivers.ursim --robot-factory``). ``extra_args`` go to ``python -m drivers.ursim`` too (e.g.
    ``["--cell", path, "--seed", "3"]``: the factory's cell_path and seed). The emulator's log goes to
    this process's stderr. Raises ``RuntimeError`` if it exits or is not ready within ``timeout`` s. Without
    ``host``, a free loopback address is drawn; if another process took one of its ports between the check
    and the emulator's bind (the emulator exits), up to ``tries`` addresses are tried.
    """
    module, _, name = robot_factory.partition(":") if isinstance(robot_factory, str) else ("", "", "")
    if not module or not name:
        raise ValueError(f"robot_factory must be 'module:function', got {robot_factory!r}")
    for attempt in range(1 if host else tries):
        h = host or free_loopback_host()
        try:
            proc = _start(h, robot_factory, extra_args, timeout, log_level)
            break
        except RuntimeError:
            if host or attempt == tries - 1:
                raise
    try:
        yield h
    finally:
        _stop(proc)
