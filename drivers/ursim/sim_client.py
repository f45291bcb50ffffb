"""Client of the emulator's sim service (``drivers.ursim.sim_service``).

``SimServiceClient`` asks the emulator for rendered frames, bin refills and simulator truth. The cameras fed
from it, ``drivers.ur.emulated_realsense.EmulatedRealSense``, sit beside the RealSense driver they run.
"""

from __future__ import annotations

import socket
import threading
from typing import Any

import numpy as np

from drivers.interface import NotConnected
from drivers.ursim.sim_service import DEFAULT_SIM_PORT, SimServiceError, recv_message, send_message


class SimServiceClient:
    """One connection to the sim service of the emulator at ``host``:``port``; thread-safe (one request at a time).

    Raises ``NotConnected`` when the service cannot be reached, ``SimServiceError`` when a request fails."""

    def __init__(self, host: str, port: int = DEFAULT_SIM_PORT, timeout: float = 150.0) -> None:
        if not isinstance(port, int) or not 0 < port < 65536:
            raise ValueError(f"sim service port {port!r} must be in 1..65535")
        self.host, self.port, self.timeout = host, port, timeout
        self._lock = threading.Lock()
        try:
            self._sock = socket.create_connection((host, port), timeout=5.0)
        except OSError as e:
            raise NotConnected(f"no sim service at {host}:{port} ({e}): is the emulator (`python -m drivers.ursim "
                               f"--host {host} --robot-factory ...`) running with a backing cell that has cameras?"
                               ) from e
        self._sock.settimeout(timeout)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def request(self, op: str, **args: Any) -> tuple[dict, list[bytes]]:
        with self._lock:
            try:
                send_message(self._sock, {"op": op, **args})
                header, payloads = recv_message(self._sock)
            except (OSError, ConnectionError) as e:
                raise SimServiceError(f"sim service {self.host}:{self.port}: {op} failed: {e}") from e
        if "error" in header:
            raise SimServiceError(f"sim service {self.host}:{self.port}: {header['error']}")
        return header, payloads

    def info(self) -> dict:
        """{"cameras": {name: {"intrinsics": {...}, "camera_to_base": 4x4 list, "near": m, "far": m}}}"""
        return self.request("info")[0]

    def frame(self, camera: str) -> tuple[np.ndarray, np.ndarray, float]:
        """(RGB uint8 H x W x 3, depth float32 H x W in m, timestamp s) rendered now."""
        h, (color, depth) = self.request("frame", camera=camera)
        shape = (int(h["height"]), int(h["width"]))
        return (np.frombuffer(color, dtype=np.uint8).reshape(*shape, 3),
                np.frombuffer(depth, dtype="<f4").reshape(shape).astype(np.float32), float(h["timestamp"]))

    def refill_if_empty(self, objects: list[str], n: int, force: bool = False) -> bool:
        """The bin reset: True if the workspace was empty (or ``force``) and ``n`` objects drawn from ``objects``
        were dropped (after clearing the bin)."""
        return bool(self.request("refill_if_empty", objects=list(objects), n=int(n), force=bool(force))[0]["refilled"])

    def note_grasp(self) -> bool:
        """Remember the object now in the fingers (for ``truth``); True if there is one."""
        return bool(self.request("note_grasp")[0]["held"])

    def grasp_object(self, position) -> str | None:
        """The name of the object a grasp at ``position`` ([x, y, z], m, base frame) went for (the one in the
        fingers, else the nearest: ``drivers.pybullet.bin.grasped_object``), or None."""
        return self.request("grasp_object", position=[float(v) for v in position])[0]["object"]

    def truth(self) -> dict:
        """{"box": int | None, "rest_point": [x, y, z] m | None, "object": name | None} of the noted object."""
        h = self.request("truth")[0]
        return {k: h.get(k) for k in ("box", "rest_point", "object")}

    def close(self) -> None:
        try:
            self._sock.close()
        except OSError:
            pass
