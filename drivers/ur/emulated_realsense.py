"""An emulated Intel RealSense D415: the real driver (``drivers.ur.realsense``) on rendered frames.

``EmulatedRealSense`` is an ``RGBDCamera`` that runs ``RealSenseCamera`` on frames rendered elsewhere (the UR
emulator's sim service, ``drivers.ursim.sim_client.SimServiceClient``, or any ``FrameSource``): it builds an
``rs.software_device`` shaped like a D415 (``SoftwareD415``: a depth sensor streaming z16 and a colour sensor
streaming rgb8 with the rendered camera's intrinsics, depth units 0.1 mm, an identity depth-to-colour
extrinsic since one renderer produces both), and on each ``read()`` pushes one freshly rendered frame pair into
it, then returns what ``RealSenseCamera.read()`` gets out of librealsense's pipeline, syncer and ``rs.align``.
So a rehearsal exercises the same camera code as a real cell. Frames are pushed on demand, never streamed: a
render stalls the emulator's control loop for ~0.1 s, which must not happen during a throw. Timestamps are the
frame source's clock (s; the emulator's controller clock).

Units: pixels for intrinsics, m for depth and poses (camera-to-base 4x4). pyrealsense2 is imported when a
``SoftwareD415`` is built (an ``EmulatedRealSense`` is constructed).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from drivers.interface import CameraError, CameraIntrinsics, NotConnected, RGBDFrame
from drivers.ur.realsense import RealSenseCamera, RealSenseConfig, import_pyrealsense2

DEPTH_UNITS = 1e-4  # m per z16 unit pushed into the software device (a D415 option; 6.5 m range)


class FrameSource(Protocol):
    """Where rendered frames come from (``drivers.ursim.sim_client.SimServiceClient`` implements it)."""

    def info(self) -> dict:
        """{"cameras": {name: {"intrinsics": {width, height, fx, fy, cx, cy}, "camera_to_base": 4x4 list (m)}}}"""
        ...

    def frame(self, camera: str) -> tuple[np.ndarray, np.ndarray, float]:
        """(RGB uint8 H x W x 3, depth float32 H x W in m (0 = no return), timestamp s) rendered now."""
        ...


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
    """A rendered camera read through ``drivers.ur.realsense.RealSenseCamera`` (see the module doc).

    Args:
        client: the frame source (the emulator's ``drivers.ursim.sim_client.SimServiceClient``).
        name: the rendered camera ('side', 'overhead').
        extrinsics: 4x4 camera-to-base pose (m) from a calibration; None leaves it unknown.
    """

    def __init__(self, client: FrameSource, name: str, extrinsics: np.ndarray | None = None) -> None:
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
