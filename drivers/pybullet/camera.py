"""Simulated RGB-D cameras (PyBullet TinyRenderer): pinhole intrinsics, linear metric depth, optional noise.

Camera frame: OpenCV (x right, y down, z forward). Depth is along the optical axis, in metres, aligned to
colour (one renderer produces both). PyBullet's depth buffer is non-linear; it is linearised with the
near/far planes. The projection matrix is built from the intrinsics (pixel centres at integer
coordinates, as OpenCV has them), so a 3D point projects with K exactly where it is rendered.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from drivers.interface import CameraIntrinsics, RGBDFrame
from drivers.pybullet.spec import CameraSpec


def camera_pose(spec: CameraSpec) -> np.ndarray:
    """4x4 camera-to-base transform (OpenCV camera frame) from position / look-at / up."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (spec.position, spec.look_at, spec.up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError(f"camera {spec.name}: 'up' {spec.up} is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def opengl_projection(K: CameraIntrinsics, near: float, far: float) -> list[float]:
    """Column-major OpenGL projection for pinhole intrinsics (image row 0 at the top), for ER_TINY_RENDERER."""
    w, h = K.width, K.height
    # TinyRenderer samples pixel (column i, row j) at window coordinates (i, h - 1 - j), the pixel's corner, not
    # its centre (i + 0.5, h - 0.5 - j) as OpenGL does; so OpenCV's cx, cy (centres at integers) map to cx, cy + 1.
    # Checked against the rendered ChArUco board of calibration/: corners land within 0.1 px of K's projection.
    cx, cy = K.cx, K.cy + 1.0
    P = np.array([[2 * K.fx / w, 0.0, 1.0 - 2 * cx / w, 0.0],
                  [0.0, 2 * K.fy / h, 2 * cy / h - 1.0, 0.0],
                  [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
                  [0.0, 0.0, -1.0, 0.0]])
    return P.T.reshape(-1).tolist()


class SimCamera:
    """Implements ``drivers.interface.RGBDCamera``; ``read()`` renders the scene at the current sim time."""

    def __init__(self, client: int, spec: CameraSpec, clock, rng: np.random.Generator, noise: bool = False):
        self._c, self.spec, self._clock, self._rng, self.noise = client, spec, clock, rng, noise
        self._K = CameraIntrinsics(spec.width, spec.height, spec.fx, spec.fy, spec.cx, spec.cy)
        self._T = camera_pose(spec)
        self._view = p.computeViewMatrix(list(spec.position), list(spec.look_at), list(spec.up))
        self._proj = opengl_projection(self._K, spec.near, spec.far)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._K

    @property
    def extrinsics(self) -> np.ndarray:
        """Simulator truth: camera-to-base (4x4)."""
        return self._T.copy()

    def read(self) -> RGBDFrame:
        s = self.spec
        _, _, rgba, zbuf, _ = p.getCameraImage(s.width, s.height, self._view, self._proj,
                                               renderer=p.ER_TINY_RENDERER, physicsClientId=self._c)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(s.height, s.width, 4)[:, :, :3].copy()
        zbuf = np.asarray(zbuf, dtype=np.float64).reshape(s.height, s.width)
        depth = s.far * s.near / (s.far - (s.far - s.near) * zbuf)
        depth[zbuf >= 1.0 - 1e-7] = 0.0  # nothing rendered: invalid, as on a RealSense
        if self.noise:
            valid = depth > 0
            depth[valid] += self._rng.normal(0.0, 1.0, valid.sum()) * s.depth_noise * depth[valid] ** 2
            if s.pixel_noise > 0:
                rgb = np.clip(rgb + self._rng.normal(0.0, s.pixel_noise, rgb.shape), 0, 255).astype(np.uint8)
        return RGBDFrame(color=rgb, depth=depth.astype(np.float32), timestamp=float(self._clock()))
