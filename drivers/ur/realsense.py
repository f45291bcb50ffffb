"""Intel RealSense D415 as a ``drivers.interface.RGBDCamera``: colour plus depth aligned to colour, in metres.

``connect()`` starts a ``pyrealsense2`` pipeline with a depth (z16) and a colour (rgb8) stream, reads the
depth scale from the device's depth sensor, takes the colour stream's intrinsics and drops a few warm-up
frames (auto-exposure settles). ``read()`` waits for a synchronised frameset, aligns depth to colour with
``rs.align(rs.stream.color)`` (librealsense reprojects every depth pixel through the depth intrinsics, the
depth-to-colour extrinsics and the colour intrinsics) and returns an ``RGBDFrame``: uint8 RGB, float32
depth in metres (0 where invalid), the colour frame's timestamp in seconds.

librealsense's aligned image keeps each point's Z in the *depth* camera frame. The ``RGBDFrame`` contract
is depth along the colour camera's optical axis, so the driver converts it exactly: for colour pixel ray
``r`` (z = 1) and depth-to-colour transform ``X_c = R X_d + t``, the colour-frame depth is
``s = (Z_d + R[:, 2] . t) / (R[:, 2] . r)`` (a per-pixel gain and offset computed once at connect). It is
small on a D415 (a near-identity rotation): a 0.25-degree rotation makes it 1-2 mm at the image edges at 0.7 m.

The device source is injectable: ``RealSenseCamera(config, device=dev)`` streams from ``dev`` (any
``rs.device``, e.g. an ``rs.software_device`` fed with synthetic frames, as ``drivers.ur.emulated_realsense``
does with the UR emulator's rendered frames) through ``pipeline.set_device``; everything after that (pipeline,
syncer, align, scale, intrinsics) is the same code path as with a USB camera. ``pyrealsense2`` is imported on
``connect()``; it needs the system library ``libusb-1.0-0``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.interface import CameraError, CameraIntrinsics, NotConnected, RGBDFrame

_INSTALL_HINT = "install it with: apt-get install -y libusb-1.0-0 && pip install pyrealsense2"


def import_pyrealsense2() -> Any:
    """Import ``pyrealsense2`` or raise ``CameraError`` saying how to install it."""
    try:
        import pyrealsense2 as rs
    except ImportError as e:  # also raised when libusb-1.0 is missing
        raise CameraError(f"pyrealsense2 is not importable ({e}); {_INSTALL_HINT}") from e
    return rs


@dataclass(frozen=True)
class RealSenseConfig:
    """Stream settings.

    Attributes:
        serial: the camera's serial number, or None for the first one found.
        width, height: colour and depth resolution (pixels); the D415 streams 640 x 480 for both.
        fps: frame rate (Hz): 6, 15, 30 or 60 on the D415.
        align_to_color: align depth to the colour image (on for the ``RGBDCamera`` contract).
        depth_along_color_axis: convert aligned depth from depth-frame Z to colour-frame Z (see above).
        warmup_frames: framesets dropped after start (auto-exposure settles).
        timeout: limit for one frameset (s).
    """

    serial: str | None = None
    width: int = 640
    height: int = 480
    fps: int = 30
    align_to_color: bool = True
    depth_along_color_axis: bool = True
    warmup_frames: int = 30
    timeout: float = 5.0

    def __post_init__(self) -> None:
        if self.serial is not None and (not isinstance(self.serial, str) or not self.serial):
            raise ValueError(f"RealSenseConfig.serial must be a non-empty string or None, got {self.serial!r}")
        for name, lo, hi in (("width", 1, 4096), ("height", 1, 4096), ("fps", 1, 300), ("warmup_frames", 0, 1000)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
                raise ValueError(f"RealSenseConfig.{name} = {v!r} is outside [{lo}, {hi}]")
        if not isinstance(self.timeout, (int, float)) or not math.isfinite(self.timeout) or not 0 < self.timeout <= 60:
            raise ValueError(f"RealSenseConfig.timeout = {self.timeout!r} s is outside (0, 60] s")


def intrinsics_from_rs(intr: Any) -> CameraIntrinsics:
    """``rs.intrinsics`` -> ``CameraIntrinsics`` (pixels)."""
    return CameraIntrinsics(width=int(intr.width), height=int(intr.height), fx=float(intr.fx), fy=float(intr.fy),
                            cx=float(intr.ppx), cy=float(intr.ppy))


def deproject_depth(depth: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Depth image (m, H x W) -> H x W x 3 points in the camera frame (m; OpenCV axes), pinhole model.

    The same mapping as librealsense's ``rs2_deproject_pixel_to_point`` without distortion, with pixel
    (u, v) meaning the pixel's centre at column u, row v."""
    h, w = depth.shape
    if (w, h) != (intrinsics.width, intrinsics.height):
        raise ValueError(f"depth is {w} x {h} but the intrinsics are for {intrinsics.width} x {intrinsics.height}")
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    z = depth.astype(np.float64)
    x = (u - intrinsics.cx) / intrinsics.fx * z
    y = (v - intrinsics.cy) / intrinsics.fy * z
    return np.stack([x, y, z], axis=-1)


class RealSenseCamera:
    """A D415 (or any RealSense with depth + colour) implementing ``drivers.interface.RGBDCamera``.

    Args:
        config: ``RealSenseConfig``.
        device: stream from this ``rs.device`` instead of discovering a USB camera (e.g. an
            ``rs.software_device``); the rest of the pipeline is unchanged.
        extrinsics: 4x4 camera-to-base pose (m) from a calibration, if known.
    """

    def __init__(self, config: RealSenseConfig | None = None, device: Any = None,
                 extrinsics: np.ndarray | None = None) -> None:
        self.config = config or RealSenseConfig()
        self._device = device
        self._extrinsics = None if extrinsics is None else _check_pose(extrinsics)
        self._rs: Any = None
        self._pipe: Any = None
        self._align: Any = None
        self._intrinsics: CameraIntrinsics | None = None
        self._depth_intrinsics: CameraIntrinsics | None = None
        self._depth_scale: float | None = None
        self._depth_to_color: np.ndarray | None = None
        self._z_gain: np.ndarray | None = None
        self._z_offset: float | None = None
        self._last_stamp_ms: float | None = None  # the colour timestamp of the last frame read()

    # -- lifecycle ------------------------------------------------------------------------------------

    @property
    def is_connected(self) -> bool:
        return self._pipe is not None

    def connect(self) -> None:
        """Start streaming; read depth scale and intrinsics; drop the warm-up frames."""
        if self._pipe is not None:
            return
        rs = import_pyrealsense2()
        c = self.config
        ctx = rs.context()
        pipe = rs.pipeline(ctx)
        cfg = rs.config()
        if self._device is not None:
            pipe.set_device(self._device)
        elif c.serial is not None:
            cfg.enable_device(c.serial)
        cfg.enable_stream(rs.stream.depth, c.width, c.height, rs.format.z16, c.fps)
        cfg.enable_stream(rs.stream.color, c.width, c.height, rs.format.rgb8, c.fps)
        try:
            profile = pipe.start(cfg)
        except RuntimeError as e:
            which = "the given device" if self._device is not None else f"serial {c.serial or '(any)'}"
            raise NotConnected(f"RealSense ({which}) could not stream depth z16 + colour rgb8 at "
                               f"{c.width} x {c.height} @ {c.fps} Hz: {e}") from e
        try:
            depth_sensor = profile.get_device().first_depth_sensor()
            self._depth_scale = float(depth_sensor.get_depth_scale())
            cprof = profile.get_stream(rs.stream.color).as_video_stream_profile()
            dprof = profile.get_stream(rs.stream.depth).as_video_stream_profile()
            self._intrinsics = intrinsics_from_rs(cprof.get_intrinsics())
            self._depth_intrinsics = intrinsics_from_rs(dprof.get_intrinsics())
            ex = dprof.get_extrinsics_to(cprof)
            t = np.eye(4)
            t[:3, :3] = np.asarray(ex.rotation, dtype=float).reshape(3, 3).T  # librealsense: column-major
            t[:3, 3] = ex.translation
            self._depth_to_color = t
            self._z_gain = self._z_offset = None
            if c.align_to_color and c.depth_along_color_axis:
                self._z_gain, self._z_offset = _depth_axis_correction(self._intrinsics, t)
        except RuntimeError as e:
            pipe.stop()
            raise CameraError(f"RealSense started but its depth scale or stream profiles are unreadable: {e}") from e
        self._rs, self._pipe = rs, pipe
        self._last_stamp_ms = None
        self._align = rs.align(rs.stream.color) if c.align_to_color else None
        try:
            for _ in range(c.warmup_frames):
                self._wait()
        except CameraError:
            self.disconnect()
            raise

    def disconnect(self) -> None:
        """Stop streaming. Safe to call twice."""
        pipe, self._pipe = self._pipe, None
        if pipe is not None:
            try:
                pipe.stop()
            except RuntimeError:
                pass

    def __enter__(self) -> RealSenseCamera:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()

    # -- RGBDCamera -----------------------------------------------------------------------------------

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """Colour-stream intrinsics (pixels); with alignment on, also the depth image's."""
        if self._intrinsics is None:
            raise NotConnected("RealSense intrinsics are known after connect()")
        return self._intrinsics

    @property
    def depth_intrinsics(self) -> CameraIntrinsics:
        """The depth stream's own intrinsics (pixels), for unaligned depth."""
        if self._depth_intrinsics is None:
            raise NotConnected("RealSense intrinsics are known after connect()")
        return self._depth_intrinsics

    @property
    def depth_scale(self) -> float:
        """Metres per z16 depth unit, read from the device's depth sensor."""
        if self._depth_scale is None:
            raise NotConnected("RealSense depth scale is known after connect()")
        return self._depth_scale

    @property
    def depth_to_color(self) -> np.ndarray:
        """4x4 transform from the depth camera frame to the colour camera frame (m), from the device."""
        if self._depth_to_color is None:
            raise NotConnected("RealSense extrinsics are known after connect()")
        return self._depth_to_color.copy()

    @property
    def extrinsics(self) -> np.ndarray | None:
        """4x4 camera (colour optical frame) to robot base pose if calibrated, else None."""
        return None if self._extrinsics is None else self._extrinsics.copy()

    @extrinsics.setter
    def extrinsics(self, pose: np.ndarray | None) -> None:
        self._extrinsics = None if pose is None else _check_pose(pose)

    def _wait(self, timeout: float | None = None) -> Any:
        if self._pipe is None:
            raise NotConnected("RealSense camera is not connected; call connect()")
        timeout = self.config.timeout if timeout is None else timeout
        try:
            return self._pipe.wait_for_frames(max(1, round(timeout * 1000)))
        except RuntimeError as e:
            raise CameraError(f"RealSense: no frameset within {timeout:.3g} s ({e})") from e

    def _wait_new(self) -> Any:
        """The next frameset whose colour frame is newer than the last one read (within ``timeout``).

        librealsense's syncer may hand out a frameset again with the slower stream's latest frame in it (the
        colour frame of the previous read beside a new depth frame); a read is a new image or an error."""
        deadline = time.monotonic() + self.config.timeout
        while True:
            frames = self._wait(max(1e-3, deadline - time.monotonic()))
            color = frames.get_color_frame()
            if self._last_stamp_ms is None or not color or color.get_timestamp() > self._last_stamp_ms:
                return frames
            if time.monotonic() >= deadline:
                raise CameraError(f"RealSense: no colour frame newer than {self._last_stamp_ms * 1e-3:.6f} s "
                                  f"within {self.config.timeout} s")

    def read(self) -> RGBDFrame:
        """Capture one aligned RGB-D frame, newer than the last one read (blocks up to ``timeout``).

        The timestamp is the colour frame's, in seconds: librealsense's global time (the host clock, since
        the epoch) for a USB camera with global time on (its default), else the device's own clock."""
        frames = self._wait_new()
        if self._align is not None:
            frames = self._align.process(frames)
        color, depth = frames.get_color_frame(), frames.get_depth_frame()
        if not color or not depth:
            raise CameraError(f"RealSense frameset lacks {'colour' if not color else 'depth'} "
                              f"({frames.size()} frames)")
        rgb = np.array(color.get_data(), dtype=np.uint8, copy=True)  # frame memory returns to the pool
        z = np.asarray(depth.get_data(), dtype=np.uint16).astype(np.float32) * np.float32(depth.get_units())
        if self._z_gain is not None and z.shape == self._z_gain.shape:
            z = np.where(z > 0, (z + self._z_offset) * self._z_gain, np.float32(0)).astype(np.float32)
        expect = (self.config.height, self.config.width)
        if rgb.shape != (*expect, 3) or z.shape != expect:
            raise CameraError(f"RealSense frame shapes colour {rgb.shape}, depth {z.shape}; expected {expect}")
        self._last_stamp_ms = color.get_timestamp()
        return RGBDFrame(color=rgb, depth=z, timestamp=self._last_stamp_ms * 1e-3)


def _depth_axis_correction(color: CameraIntrinsics, depth_to_color: np.ndarray) -> tuple[np.ndarray, float]:
    """Per-pixel gain and an offset turning depth-frame Z (m) at a colour pixel into colour-frame Z (m)."""
    col = depth_to_color[:3, 2]  # R[:, 2]: the depth camera's z axis in the colour frame
    u, v = np.meshgrid(np.arange(color.width, dtype=np.float64), np.arange(color.height, dtype=np.float64))
    denom = col[0] * (u - color.cx) / color.fx + col[1] * (v - color.cy) / color.fy + col[2]
    return (1.0 / denom).astype(np.float32), float(col @ depth_to_color[:3, 3])


def _check_pose(pose: Any) -> np.ndarray:
    t = np.asarray(pose, dtype=float)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise ValueError(f"extrinsics must be a finite 4x4 matrix, got shape {t.shape}")
    r = t[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or not np.isclose(np.linalg.det(r), 1.0, atol=1e-6):
        raise ValueError("extrinsics rotation block is not a rotation matrix")
    if not np.allclose(t[3], [0, 0, 0, 1]):
        raise ValueError(f"extrinsics last row must be [0, 0, 0, 1], got {t[3]}")
    return t
