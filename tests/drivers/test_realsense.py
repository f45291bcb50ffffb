"""RealSenseCamera through the real librealsense path, without a camera.

An ``rs.software_device`` with a depth sensor and a colour sensor (D415-like intrinsics at 640 x 480, a
depth-to-colour extrinsic with a 15 mm baseline and a small rotation, depth units of 0.1 mm) stands in for
the USB camera: the driver streams it through ``rs.pipeline`` (``pipeline.set_device``), the syncer and
``rs.align``, exactly as it would a D415. The scene is a tilted plane with a box in front of it, rendered
analytically in the depth camera; the test predicts, from the same geometry, what every colour pixel must
see and checks the driver's metric depth, colour pixels, intrinsics, depth scale and timestamps.
"""

from __future__ import annotations

import itertools
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

rs = pytest.importorskip("pyrealsense2", reason="pyrealsense2 (needs the libusb-1.0-0 system library) is missing")

from drivers.interface import CameraError, CameraIntrinsics, RGBDCamera  # noqa: E402
from drivers.ur.realsense import RealSenseCamera, RealSenseConfig, deproject_depth  # noqa: E402

W, H, FPS = 640, 480, 30
DEPTH_UNITS = 1e-4  # m per z16 unit (a D415 option; the default is 1e-3)
K_DEPTH = (596.3, 596.3, 318.9, 241.2)  # fx, fy, cx, cy (pixels)
K_COLOR = (615.6, 615.9, 322.4, 238.7)


def _rot(ax: float, ay: float) -> np.ndarray:
    cx, sx, cy, sy = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    return ry @ rx


R_DC = _rot(np.radians(0.15), np.radians(-0.25))  # depth -> colour rotation (not symmetric on purpose)
T_DC = np.array([0.0149, 0.0002, 0.0003])  # m, depth -> colour translation

# Scene, in the depth camera frame: plane Z = Z0 + A X + B Y; a box face at Z = BOX_Z over the rectangle below.
Z0, A, B = 0.72, 0.25, -0.15
BOX_Z, BOX_X, BOX_Y = 0.60, (-0.06, 0.05), (-0.05, 0.07)


def _rays(k, w=W, h=H):
    fx, fy, cx, cy = k
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    return (u - cx) / fx, (v - cy) / fy


def render_depth_frame() -> np.ndarray:
    """Depth along the depth camera's axis (m) for each depth pixel."""
    rx, ry = _rays(K_DEPTH)
    z_plane = Z0 / (1 - A * rx - B * ry)
    x_box, y_box = BOX_Z * rx, BOX_Z * ry
    on_box = (x_box >= BOX_X[0]) & (x_box <= BOX_X[1]) & (y_box >= BOX_Y[0]) & (y_box <= BOX_Y[1])
    return np.where(on_box & (BOX_Z < z_plane), BOX_Z, z_plane)


def expected_aligned_depth(frame: str = "color") -> np.ndarray:
    """For each colour pixel, the depth of the surface point it sees: along the colour camera's axis
    (``frame="color"``, the RGBDFrame contract) or the depth camera's Z there (``"depth"``, what
    librealsense's aligned image holds before the driver's conversion)."""
    rx, ry = _rays(K_COLOR)
    rays_c = np.stack([rx, ry, np.ones_like(rx)], -1)  # colour-frame rays, z = 1
    # A point on a colour ray at colour depth s: X_d = R^T (s r - t).
    rt = R_DC.T
    o_d = -(rt @ T_DC)  # ray origin in the depth frame
    d_d = rays_c @ rt.T  # ray direction in the depth frame
    # plane: Z - A X - B Y = Z0  ->  n . X = Z0
    n = np.array([-A, -B, 1.0])
    s_plane = (Z0 - n @ o_d) / (d_d @ n)
    p_plane = o_d + s_plane[..., None] * d_d
    s_box = (BOX_Z - o_d[2]) / d_d[..., 2]
    p_box = o_d + s_box[..., None] * d_d
    on_box = ((p_box[..., 0] >= BOX_X[0]) & (p_box[..., 0] <= BOX_X[1]) & (p_box[..., 1] >= BOX_Y[0])
              & (p_box[..., 1] <= BOX_Y[1]) & (s_box < s_plane))
    if frame == "depth":
        return np.where(on_box, p_box[..., 2], p_plane[..., 2])
    return np.where(on_box, s_box, s_plane)


def color_pattern() -> np.ndarray:
    """Each pixel encodes its own (u, v): R = u mod 256, G = v mod 256, B = 16 (u // 256) + v // 256."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    return np.stack([u % 256, v % 256, 16 * (u // 256) + v // 256], -1).astype(np.uint8)


def _rs_intrinsics(k):
    i = rs.intrinsics()
    i.width, i.height = W, H
    i.fx, i.fy, i.ppx, i.ppy = k
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


class SoftwareD415:
    """A software device shaped like a D415 (one depth, one colour stream) and a thread that feeds it."""

    def __init__(self, feed: bool = True) -> None:
        self.dev = rs.software_device()
        self.dev.register_info(rs.camera_info.name, "Software D415")
        self.dev.register_info(rs.camera_info.serial_number, "000000000415")
        self.depth_sensor = self.dev.add_sensor("Stereo Module")
        self.color_sensor = self.dev.add_sensor("RGB Camera")
        self.depth_profile = self._stream(self.depth_sensor, rs.stream.depth, rs.format.z16, 2, K_DEPTH, uid=0)
        self.color_profile = self._stream(self.color_sensor, rs.stream.color, rs.format.rgb8, 3, K_COLOR, uid=1)
        self.depth_sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS)
        ex = rs.extrinsics()
        ex.rotation = list(R_DC.T.ravel())  # column-major
        ex.translation = list(T_DC)
        self.depth_profile.register_extrinsics_to(self.color_profile, ex)
        self.dev.create_matcher(rs.matchers.default)
        self.depth_z16 = np.round(render_depth_frame() / DEPTH_UNITS).astype(np.uint16)
        self.color = color_pattern()
        self.pushed_ms: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._feed, daemon=True) if feed else None
        if self._thread:
            self._thread.start()

    @staticmethod
    def _stream(sensor, kind, fmt, bpp, k, uid):
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid = kind, 0, uid
        vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = W, H, FPS, bpp, fmt
        vs.intrinsics = _rs_intrinsics(k)
        return sensor.add_video_stream(vs, True)

    def _frame(self, pixels, bpp, profile, n, t_ms):
        f = rs.software_video_frame()
        f.pixels, f.bpp, f.stride = pixels, bpp, W * bpp
        f.timestamp, f.domain, f.frame_number = t_ms, rs.timestamp_domain.hardware_clock, n
        f.profile = profile.as_video_stream_profile()
        return f

    def _feed(self) -> None:
        n = 0
        while not self._stop.is_set():
            t_ms = 1000.0 + n * 1000.0 / FPS
            self.pushed_ms.append(t_ms)  # before the frames: a reader may see them at once
            d = self._frame(self.depth_z16, 2, self.depth_profile, n, t_ms)
            d.depth_units = DEPTH_UNITS
            self.depth_sensor.on_video_frame(d)
            self.color_sensor.on_video_frame(self._frame(self.color, 3, self.color_profile, n, t_ms))
            n += 1
            time.sleep(0.004)  # faster than real time; the pipeline keeps the newest

    def stop(self) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join()


@pytest.fixture(scope="module")
def streaming():
    sw = SoftwareD415()
    cam = RealSenseCamera(RealSenseConfig(warmup_frames=3, timeout=5.0), device=sw.dev)
    cam.connect()
    yield sw, cam
    cam.disconnect()
    sw.stop()


def test_it_is_an_rgbd_camera_with_the_colour_streams_intrinsics_and_the_devices_depth_scale(streaming):
    _, cam = streaming
    assert isinstance(cam, RGBDCamera)
    k = cam.intrinsics
    assert isinstance(k, CameraIntrinsics)
    assert (k.width, k.height) == (W, H)
    np.testing.assert_allclose([k.fx, k.fy, k.cx, k.cy], K_COLOR, rtol=1e-6)
    np.testing.assert_allclose(
        [cam.depth_intrinsics.fx, cam.depth_intrinsics.fy, cam.depth_intrinsics.cx, cam.depth_intrinsics.cy],
        K_DEPTH, rtol=1e-6)
    assert cam.depth_scale == pytest.approx(DEPTH_UNITS, rel=1e-6)
    t = cam.depth_to_color
    np.testing.assert_allclose(t[:3, :3], R_DC, atol=1e-6)
    np.testing.assert_allclose(t[:3, 3], T_DC, atol=1e-7)
    assert cam.extrinsics is None


def test_read_returns_rgb_uint8_and_metric_float32_depth_aligned_to_colour(streaming):
    sw, cam = streaming
    frame = cam.read()
    assert frame.color.dtype == np.uint8 and frame.color.shape == (H, W, 3)
    assert frame.depth.dtype == np.float32 and frame.depth.shape == (H, W)
    np.testing.assert_array_equal(frame.color, sw.color)  # RGB order kept, no resampling of colour

    want = expected_aligned_depth()
    valid = frame.depth > 0
    assert valid.mean() > 0.97, f"only {valid.mean():.1%} of colour pixels got a depth"
    err = np.abs(frame.depth[valid] - want[valid])
    # librealsense splats each depth pixel over the colour pixels it covers and keeps the nearest, which
    # on this tilted plane biases aligned depth by about -0.2 mm; beyond that it is exact.
    assert np.median(err) < 4e-4, f"median aligned-depth error {np.median(err) * 1e3:.2f} mm"
    assert np.mean(err > 3e-3) < 0.01, f"{np.mean(err > 3e-3):.2%} of pixels off by > 3 mm (edges only expected)"

    # The same check on the raw (unaligned) depth image fails: alignment is doing the work.
    raw = sw.depth_z16.astype(np.float32) * DEPTH_UNITS
    raw_err = np.abs(raw - want)
    assert np.mean(raw_err > 3e-3) > 5 * np.mean(err > 3e-3)

    # The box's face: where the geometry puts it in the colour image, at its colour-frame depth.
    box_c = np.abs(expected_aligned_depth("depth") - BOX_Z) < 1e-9
    assert box_c.sum() > 10_000
    assert np.median(np.abs(frame.depth[box_c] - want[box_c])) < 2e-4


def test_without_the_axis_conversion_depth_is_librealsense_s_depth_frame_z():
    sw = SoftwareD415()
    cam = RealSenseCamera(RealSenseConfig(warmup_frames=2, depth_along_color_axis=False), device=sw.dev)
    try:
        cam.connect()
        frame = cam.read()
    finally:
        cam.disconnect()
        sw.stop()
    valid = frame.depth > 0
    err_depth_z = np.abs(frame.depth - expected_aligned_depth("depth"))[valid]
    err_color_z = np.abs(frame.depth - expected_aligned_depth("color"))[valid]
    assert np.median(err_depth_z) < 4e-4
    assert np.median(err_color_z) > 3 * np.median(err_depth_z)  # the conversion matters at this extrinsic


def test_timestamps_are_the_colour_frames_in_seconds_and_increase(streaming):
    sw, cam = streaming
    stamps = [cam.read().timestamp for _ in range(4)]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    pushed = np.array(sw.pushed_ms) * 1e-3
    for s in stamps:
        assert np.min(np.abs(pushed - s)) < 1e-6


def test_deproject_depth_matches_librealsense_and_lands_on_the_scene(streaming):
    _, cam = streaming
    frame = cam.read()
    pts = deproject_depth(frame.depth, cam.intrinsics)
    intr = _rs_intrinsics(K_COLOR)
    for u, v in [(0, 0), (100, 400), (320, 240), (639, 479), (517, 33)]:
        z = float(frame.depth[v, u])
        if z > 0:
            np.testing.assert_allclose(pts[v, u], rs.rs2_deproject_pixel_to_point(intr, [u, v], z), atol=1e-6)
    # Deprojected colour pixels off the box lie on the scene's plane (mapped into the depth frame).
    plane_c = (np.abs(expected_aligned_depth("depth") - BOX_Z) > 1e-3) & (frame.depth > 0)
    p_d = (pts[plane_c] - T_DC) @ R_DC  # colour -> depth frame: R^T (p - t)
    resid = p_d[:, 2] - (Z0 + A * p_d[:, 0] + B * p_d[:, 1])
    assert np.median(np.abs(resid)) < 4e-4  # the same ~0.2 mm splatting bias as above
    assert np.percentile(np.abs(resid), 99) < 1e-3


def test_read_without_frames_raises_camera_error_and_connect_cleans_up():
    sw = SoftwareD415(feed=False)
    try:
        cam = RealSenseCamera(RealSenseConfig(warmup_frames=0, timeout=0.2), device=sw.dev)
        cam.connect()
        t0 = time.monotonic()
        with pytest.raises(CameraError, match=r"no frameset within 0.2 s"):
            cam.read()
        assert time.monotonic() - t0 < 2.0
        cam.disconnect()
        cam = RealSenseCamera(RealSenseConfig(warmup_frames=2, timeout=0.2), device=sw.dev)
        with pytest.raises(CameraError):
            cam.connect()
        assert not cam.is_connected
    finally:
        sw.stop()


class _RepeatingPipe:
    """A pipeline that hands out one frameset ``repeats`` times first (as librealsense's syncer may, with the
    slower stream's latest frame in it again), then the real pipeline's."""

    def __init__(self, pipe, frames, repeats: int) -> None:
        self.pipe, self.frames, self.repeats = pipe, frames, repeats

    def wait_for_frames(self, ms: int):
        if self.repeats > 0:
            self.repeats -= 1
            return self.frames
        return self.pipe.wait_for_frames(ms)


def test_a_read_returns_a_newer_colour_frame_than_the_last_or_raises(streaming):
    _, cam = streaming
    real = cam._pipe
    frames = real.wait_for_frames(5000)
    frames.keep()
    first = frames.get_color_frame().get_timestamp() * 1e-3
    try:
        cam._pipe = _RepeatingPipe(real, frames, repeats=3)
        assert cam.read().timestamp == pytest.approx(first)
        assert cam.read().timestamp > first  # the two repeats skipped, a new frame read
        cam._pipe = _RepeatingPipe(real, frames, repeats=10**9)
        cam._last_stamp_ms = first * 1e3
        cam.config = replace(cam.config, timeout=0.2)
        t0 = time.monotonic()
        with pytest.raises(CameraError, match=rf"no colour frame newer than {first:.6f} s within 0.2 s"):
            cam.read()
        assert time.monotonic() - t0 < 2.0
    finally:
        cam._pipe, cam.config = real, replace(cam.config, timeout=5.0)


def test_before_connect_nothing_is_known_and_read_raises_not_connected():
    from drivers.interface import NotConnected

    cam = RealSenseCamera()
    with pytest.raises(NotConnected):
        cam.read()
    with pytest.raises(NotConnected):
        _ = cam.intrinsics
    with pytest.raises(NotConnected):
        _ = cam.depth_scale


@pytest.mark.parametrize("kwargs, match", [
    ({"width": 0}, r"width = 0 is outside \[1, 4096\]"),
    ({"fps": 0}, r"fps = 0"),
    ({"timeout": -1.0}, r"timeout = -1.0 s is outside"),
    ({"serial": ""}, r"serial must be"),
    ({"warmup_frames": -1}, r"warmup_frames = -1"),
])
def test_config_validation_names_the_value_and_limit(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RealSenseConfig(**kwargs)


def test_extrinsics_must_be_a_rigid_transform():
    pose = np.eye(4)
    pose[:3, 3] = [0.5, 0.0, 0.6]
    cam = RealSenseCamera(extrinsics=pose)
    np.testing.assert_allclose(cam.extrinsics, pose)
    bad = pose.copy()
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="not a rotation"):
        RealSenseCamera(extrinsics=bad)


def test_a_missing_pyrealsense2_is_a_camera_error_with_the_install_line(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # makes 'import pyrealsense2' raise ImportError
    with pytest.raises(CameraError, match=r"apt-get install -y libusb-1.0-0 && pip install pyrealsense2"):
        RealSenseCamera().connect()


class _RenderedFrames:
    """A ``drivers.ur.emulated_realsense.FrameSource``: one 'side' camera rendering a tilted plane with a fresh
    colour pattern per frame, on a clock that advances 0.1 s per frame."""

    K = CameraIntrinsics(width=160, height=120, fx=154.0, fy=154.0, cx=80.0, cy=60.0)

    def __init__(self) -> None:
        self.t, self.sent = 10.0, []
        self.pose = np.eye(4)
        self.pose[:3, 3] = [0.0, -1.45, 0.45]

    def info(self) -> dict:
        k = self.K
        return {"cameras": {"side": {"intrinsics": {"width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy,
                                                    "cx": k.cx, "cy": k.cy},
                                     "camera_to_base": self.pose.tolist(), "near": 0.1, "far": 3.0}}}

    def frame(self, camera: str):
        k = self.K
        rx, ry = _rays((k.fx, k.fy, k.cx, k.cy), k.width, k.height)
        depth = (0.8 / (1 - 0.2 * rx + 0.1 * ry)).astype(np.float32)
        color = np.random.default_rng(len(self.sent)).integers(0, 256, (k.height, k.width, 3), dtype=np.uint8)
        self.t += 0.1
        self.sent.append((color, depth, self.t))
        return color, depth, self.t


def test_the_emulated_realsense_reads_rendered_frames_through_the_real_driver():
    from drivers.interface import NotConnected
    from drivers.ur.emulated_realsense import DEPTH_UNITS as PUSHED_UNITS
    from drivers.ur.emulated_realsense import EmulatedRealSense

    src = _RenderedFrames()
    with pytest.raises(CameraError, match=r"no camera 'top' \(it has side\)"):
        EmulatedRealSense(src, "top")
    cam = EmulatedRealSense(src, "side")
    np.testing.assert_array_equal(cam.true_pose, src.pose)
    with pytest.raises(NotConnected, match="call connect"):
        cam.read()
    cam.connect()
    try:
        assert isinstance(cam, RGBDCamera) and cam.extrinsics is None
        k = cam.intrinsics
        assert (k.width, k.height, k.fx, k.cx) == (160, 120, 154.0, 80.0)
        for _ in range(2):  # each read pushes one fresh frame pair and gets that pair back
            frame = cam.read()
            color, depth, t = src.sent[-1]
            np.testing.assert_array_equal(frame.color, color)
            assert frame.timestamp == pytest.approx(t, abs=1e-6)
            valid = frame.depth > 0
            # rs.align splats each depth pixel over the colour pixels it covers, even for an identity extrinsic:
            # a few holes, and a few pixels take a neighbour's depth (~1 mm per pixel on this slope)
            assert valid.mean() > 0.9
            err = np.abs(frame.depth[valid] - depth[valid])
            assert np.median(err) < PUSHED_UNITS and np.max(err) < 2e-3
    finally:
        cam.disconnect()
