"""The emulator's sim service: what a rehearsal needs from the simulated cell beyond the UR controller.

A real cell has cameras on USB, an operator who refills the bin, and no ground truth. The emulator's process
owns the simulated scene, so it serves those over TCP on its own port (``python -m drivers.ursim --sim-port``,
default 30020; not a UR port, emulator-only):

- ``info``: the cameras (intrinsics in px, the true camera-to-base pose 4x4 in m, clip planes in m);
- ``frame``: one rendered RGB-D frame of a camera (uint8 RGB H x W x 3, float32 depth in m along the optical
  axis, 0 = no return; timestamp = the controller's clock in s);
- ``refill_if_empty``: the paper's bin reset (no object left in the workspace -> drop ``n`` fresh objects;
  with ``force``, clear the bin and drop them anyway);
- ``note_grasp`` / ``truth``: which object the fingers hold, and where it came to rest (evaluation only).
- ``grasp_object``: which object a grasp went for, held or not (evaluation only).

Refills and truth are ``drivers.pybullet.bin``'s, the same functions the loop's simulated cell IO uses: an
object is in a box when its centre of mass lies in the box's footprint below the box tops (the table top
plus the first box's height).

Every call into PyBullet runs on the controller's loop thread (``Controller.call``), between periods, so the
scene is never touched from two threads. Rendering a 640 x 480 frame takes ~0.1 s: that period runs late
(the loop catches up), which is harmless while the arm stands still, as it does when the app captures.

Wire format (both directions): a 4-byte big-endian length, a UTF-8 JSON header of that length, then the
binary payloads whose byte sizes the header lists under ``"payload"`` (requests have none). A request header
holds ``"op"`` and its arguments; a reply holds the results or ``"error"`` (a message naming the problem).
"""

from __future__ import annotations

import json
import logging
import math
import socket
import struct
import threading
from typing import Any

import numpy as np

log = logging.getLogger("drivers.ursim")

DEFAULT_SIM_PORT = 30020
MAX_HEADER = 1 << 20  # bytes
MAX_PAYLOAD = 64 << 20  # bytes per payload
REFILL_TIMEOUT = 120.0  # s of wall time a refill may take (dropping and settling objects in the loop thread)
FRAME_TIMEOUT = 10.0  # s of wall time for one rendered frame


class SimServiceError(RuntimeError):
    """A sim-service request failed (bad request, unknown camera, connection lost, ...)."""


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(min(n - len(buf), 1 << 20))
        if not chunk:
            raise ConnectionError("sim service connection closed")
        buf += chunk
    return bytes(buf)


def send_message(sock: socket.socket, header: dict, payloads: tuple[bytes, ...] = ()) -> None:
    """Send one message: header (JSON) plus binary payloads."""
    header = {**header, "payload": [len(p) for p in payloads]}
    text = json.dumps(header).encode()
    sock.sendall(struct.pack(">I", len(text)) + text)
    for p in payloads:
        sock.sendall(p)


def recv_message(sock: socket.socket) -> tuple[dict, list[bytes]]:
    """Receive one message; raises ``ConnectionError`` when the peer closed, ``SimServiceError`` on bad framing."""
    (n,) = struct.unpack(">I", _recv_exact(sock, 4))
    if n > MAX_HEADER:
        raise SimServiceError(f"sim service header of {n} bytes exceeds {MAX_HEADER}")
    try:
        header = json.loads(_recv_exact(sock, n))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SimServiceError(f"sim service header is not JSON: {e}") from e
    sizes = header.get("payload", [])
    if not isinstance(header, dict) or not isinstance(sizes, list) or any(
            not isinstance(s, int) or not 0 <= s <= MAX_PAYLOAD for s in sizes):
        raise SimServiceError(f"sim service header has bad payload sizes {sizes!r} (each in [0, {MAX_PAYLOAD}])")
    return header, [_recv_exact(sock, s) for s in sizes]


class SimService:
    """Serves the simulated cell behind an emulator (``cell``: a ``drivers.pybullet.cell.SimCell``).

    ``controller`` runs every scene call on its loop thread (``drivers.ursim.controller.Controller``)."""

    def __init__(self, controller, cell, host: str, port: int = DEFAULT_SIM_PORT) -> None:
        if not getattr(cell, "cameras", None):
            raise ValueError("the sim service needs a backing cell with cameras (SimCell.cameras is empty)")
        self.controller, self.cell, self.host, self.port = controller, cell, host, port
        self._held: int | None = None
        self._server: socket.socket | None = None

    def start(self) -> None:
        """Listen and serve in daemon threads; returns once the socket listens."""
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((self.host, self.port))
        except OSError as e:
            s.close()
            raise OSError(e.errno, f"ursim sim service: cannot listen on {self.host}:{self.port}: {e.strerror}") from e
        s.listen(4)
        self._server = s
        threading.Thread(target=self._accept, name=f"sim-service:{self.port}", daemon=True).start()
        log.info("sim service on %s:%d (cameras %s)", self.host, self.port, ", ".join(self.cell.cameras))

    def close(self) -> None:
        if self._server is not None:
            try:
                self._server.close()
            except OSError:
                pass
            self._server = None

    def _accept(self) -> None:
        while self._server is not None:
            try:
                conn, addr = self._server.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            threading.Thread(target=self._serve, args=(conn,), name=f"sim-service-{addr[1]}", daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        with conn:
            while True:
                try:
                    req, _ = recv_message(conn)
                except (ConnectionError, OSError):
                    return
                except SimServiceError as e:
                    send_message(conn, {"error": str(e)})
                    return
                try:
                    header, payloads = self.handle(req)
                except Exception as e:  # every failure goes back to the client as a message
                    log.warning("sim service: %s failed: %s", req.get("op"), e)
                    header, payloads = {"error": f"{req.get('op')!r}: {e}"}, ()
                try:
                    send_message(conn, header, payloads)
                except OSError:
                    return

    # --- requests --------------------------------------------------------------------------------
    def handle(self, req: dict) -> tuple[dict, tuple[bytes, ...]]:
        """One request -> (reply header, payloads). Raises ``ValueError`` naming a bad argument."""
        from drivers.pybullet.bin import held_object, refill_bin  # the service side only: clients need no PyBullet

        op = req.get("op")
        if op == "info":
            return self._info(), ()
        if op == "frame":
            return self._frame(req.get("camera"))
        if op == "refill_if_empty":
            objects, n = req.get("objects"), req.get("n")
            if not isinstance(objects, list) or not objects or not all(isinstance(o, str) for o in objects):
                raise ValueError(f"objects = {objects!r} must be a non-empty list of set names or URDF paths")
            if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= 100:
                raise ValueError(f"n = {n!r} must be an integer in [1, 100]")
            force = req.get("force", False)
            if not isinstance(force, bool):
                raise ValueError(f"force = {force!r} must be true or false")
            refilled = self.controller.call(lambda: refill_bin(self.cell, objects, n, force), timeout=REFILL_TIMEOUT)
            return {"refilled": bool(refilled)}, ()
        if op == "note_grasp":
            self._held = self.controller.call(lambda: held_object(self.cell))
            return {"held": self._held is not None}, ()
        if op == "grasp_object":
            pos = req.get("position")
            if (not isinstance(pos, list) or len(pos) != 3
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                               for v in pos)):
                raise ValueError(f"position = {pos!r} must be [x, y, z], three finite numbers (m, base frame)")
            return {"object": self.controller.call(lambda: self._grasp_object(pos))}, ()
        if op == "truth":
            return self.controller.call(self._truth), ()
        raise ValueError(f"unknown op {op!r} (info, frame, refill_if_empty, note_grasp, grasp_object, truth)")

    def _grasp_object(self, position: list) -> str | None:
        """The name of the object a grasp at ``position`` (m, base frame) went for (``grasped_object``), or None."""
        from drivers.pybullet.bin import grasped_object_name

        return grasped_object_name(self.cell, position)

    def _info(self) -> dict:
        cams = {}
        for name, cam in self.cell.cameras.items():
            k = cam.intrinsics
            cams[name] = {"intrinsics": {"width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy, "cx": k.cx,
                                         "cy": k.cy},
                          "camera_to_base": cam.extrinsics.tolist(), "near": cam.spec.near, "far": cam.spec.far}
        return {"cameras": cams}

    def _frame(self, name: Any) -> tuple[dict, tuple[bytes, ...]]:
        cam = self.cell.cameras.get(name) if isinstance(name, str) else None
        if cam is None:
            raise ValueError(f"camera {name!r} does not exist (cameras: {', '.join(self.cell.cameras)})")
        frame = self.controller.call(cam.read, timeout=FRAME_TIMEOUT)
        color = np.ascontiguousarray(frame.color, dtype=np.uint8)
        depth = np.ascontiguousarray(frame.depth, dtype="<f4")
        h, w = depth.shape
        return ({"camera": name, "timestamp": float(frame.timestamp), "width": w, "height": h},
                (color.tobytes(), depth.tobytes()))

    def _truth(self) -> dict:
        """Where the last grasped object is (``drivers.pybullet.bin.rest_truth``): its box (if it lies below the
        box tops inside one), its rest point (m, base frame) and its name; all None without a noted object."""
        from drivers.pybullet.bin import rest_truth

        found = rest_truth(self.cell, self._held)
        if found is None:
            return {"box": None, "rest_point": None, "object": None}
        box, pos = found
        return {"box": box, "rest_point": [float(v) for v in pos], "object": self.cell.objects[self._held]}
