"""Client of the emulator's sim service (``drivers.ursim.sim_service``), and cameras fed from it.

``SimServiceClient`` asks the emulator for rendered frames, bin refills and simulator truth.

``EmulatedRealSense`` is an ``RGBDCamera`` that runs the *real* RealSense driver (``drivers.ur.realsense``)
on frames rendered by the emulator: it builds an ``rs.software_device`` shaped like a D415 (a depth sensor
streaming z16 and a colour sensor streaming rgb8 with the simulated camera's intrinsics, depth units
0.1 mm, an identity depth-to-colour extrinsic since one renderer produces both), and on each ``read()``
pushes one freshly rendered frame pair into it, then returns what ``RealSenseCamera.read()`` gets out of
librealsense's pipeline, syncer and ``rs.align``. So a rehearsal exercises the same camera code as a real
cell. Frames are pushed on demand, never streamed: a render stalls the emulator's control loop for ~0.1 s,
which must not happen during a throw. Timestamps are the emulator's controller clock (s).

pyrealsense2 is imported when an ``EmulatedRealSense`` connects.
"""

from __future__ import annotations

import socket
import threading
from typing import Any

import numpy as np

from drivers.interface import CameraError, CameraIntrinsics, NotConnected, RGBDFrame
from drivers.ursim.sim_service import DEFAULT_SIM_PORT, SimServiceError, recv_message, send_message

DEPTH_UNITS = 1e-4  # m per z16 unit pushed into the software device (a D415 option; 6.5 m range)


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
            raise NotConnected(f"no sim service at {host}:{port} ({e}): is `python -m drivers.ursim --host {host}` "
                               f"running with a backing cell that has cameras?") from e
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

    def truth(self) -> dict:
        """{"box": int | None, "rest_point": [x, y, z] m | None, "object": name | None} of the noted object."""
        h = self.request("truth")[0]
        return {k: h.get(k) for k in ("box", "rest_point", "object")}

    def close(self) -> None:
        try:
            self._sock.close()
        except OSError:
            pass


def _rs_intrinsics(rs, k: CameraIntrinsics):
    i = rs.intrinsics()
    i.width, i.height = k.width, k.height
    i.fx, i.fy, i.ppx, i.ppy = k.fx, k.fy, k.cx, k.cy
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


class SoftwareD415:
    """An ``rs.software_device`` with a depth (z16) and a colour (rgb8) sensor; ``push`` feeds one frame pair."""

    def __init__(self, intrinsics: CameraIntrinsics, name: str, fps: int = 30) -> None:
        from drivers.ur.realsense import import_pyrealsense2

        rs = self._rs = import_pyrealsense2()
        self.intrinsics, self.fps = intrinsics, fps
        self.device = dev = rs.software_device()
        dev.register_info(rs.camera_info.name, f"ursim {name} (software D415)")
        dev.register_info(rs.camera_info.serial_number, f"ursim-{name}")
        self._depth_sensor = dev.add_sensor("Stereo Module")
        self._color_sensor = dev.add_sensor("RGB Camera")
        self._depth_profile = self._stream(self._depth_sensor, rs.stream.depth, rs.format.z16, 2, uid=0)
        self._color_profile = self._stream(self._color_sensor, rs.stream.color, rs.format.rgb8, 3, uid=1)
        self._depth_sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS)
        ex = rs.extrinsics()
        ex.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        ex.translation = [0.0, 0.0, 0.0]
        self._depth_profile.register_extrinsics_to(self._color_profile, ex)
        dev.create_matcher(rs.matchers.default)
        self._n = 0
        self._keep: tuple = ()  # librealsense reads the pixel buffers after on_video_frame returns

    def _stream(self, sensor, kind, fmt, bpp: int, uid: int):
        rs, k = self._rs, self.intrinsics
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid = kind, 0, uid
        vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = k.width, k.height, self.fps, bpp, fmt
        vs.intrinsics = _rs_intrinsics(rs, k)
        return sensor.add_video_stream(vs, True)

    def _frame(self, pixels: np.ndarray, bpp: int, profile, t_ms: float):
        rs = self._rs
        f = rs.software_video_frame()
        f.pixels, f.bpp, f.stride = pixels, bpp, self.intrinsics.width * bpp
        f.timestamp, f.domain, f.frame_number = t_ms, rs.timestamp_domain.hardware_clock, self._n
        f.profile = profile.as_video_stream_profile()
        return f

    def push(self, color: np.ndarray, depth: np.ndarray, timestamp: float) -> None:
        """Feed RGB (uint8 H x W x 3), depth (m, 0 = invalid) and their timestamp (s) as one synchronised pair."""
        k = self.intrinsics
        if color.shape != (k.height, k.width, 3) or depth.shape != (k.height, k.width):
            raise CameraError(f"pushed frame shapes colour {color.shape}, depth {depth.shape} do not match "
                              f"{k.width} x {k.height}")
        z16 = np.clip(np.round(np.nan_to_num(depth, nan=0.0, posinf=0.0) / DEPTH_UNITS), 0, 65535).astype(np.uint16)
        rgb = np.ascontiguousarray(color, dtype=np.uint8)
        self._n += 1
        t_ms = timestamp * 1e3
        d = self._frame(z16, 2, self._depth_profile, t_ms)
        d.depth_units = DEPTH_UNITS
        self._keep = (z16, rgb)
        self._depth_sensor.on_video_frame(d)
        self._color_sensor.on_video_frame(self._frame(rgb, 3, self._color_profile, t_ms))


class EmulatedRealSense:
    """A camera of the emulated cell, read through ``drivers.ur.realsense.RealSenseCamera`` (see the module doc).

    Args:
        client: the emulator's ``SimServiceClient``.
        name: the simulated camera ('side', 'overhead').
        extrinsics: 4x4 camera-to-base pose (m) from a calibration; None leaves it unknown.
    """

    def __init__(self, client: SimServiceClient, name: str, extrinsics: np.ndarray | None = None) -> None:
        from drivers.ur.realsense import RealSenseCamera, RealSenseConfig

        cams = client.info()["cameras"]
        if name not in cams:
            raise CameraError(f"the emulator has no camera {name!r} (it has {', '.join(cams) or 'none'})")
        self.client, self.name = client, name
        self.true_pose = np.asarray(cams[name]["camera_to_base"], dtype=float)  # simulator truth, 4x4
        k = CameraIntrinsics(**cams[name]["intrinsics"])
        self.source = SoftwareD415(k, name)
        cfg = RealSenseConfig(serial=None, width=k.width, height=k.height, fps=self.source.fps, warmup_frames=0,
                              timeout=5.0)
        self.camera = RealSenseCamera(cfg, device=self.source.device, extrinsics=extrinsics)

    def connect(self) -> EmulatedRealSense:
        self.camera.connect()
        return self

    def disconnect(self) -> None:
        self.camera.disconnect()

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.camera.intrinsics

    @property
    def extrinsics(self) -> np.ndarray | None:
        return self.camera.extrinsics

    @extrinsics.setter
    def extrinsics(self, pose: np.ndarray | None) -> None:
        self.camera.extrinsics = pose

    def read(self) -> RGBDFrame:
        """Render a frame in the emulator, push it through the software device, read it back through the driver."""
        if not self.camera.is_connected:
            raise NotConnected(f"emulated RealSense {self.name!r} is not connected; call connect()")
        color, depth, t = self.client.frame(self.name)
        self.source.push(color, depth, t)
        return self.camera.read()
