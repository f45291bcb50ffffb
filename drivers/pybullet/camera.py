"""Simulated RGB-D cameras (PyBullet TinyRenderer): pinhole intrinsics, linear metric depth, optional noise.

Camera frame: OpenCV (x right, y down, z forward). Depth is along the optical axis, in metres, aligned to
colour (one renderer produces both). PyBullet's depth buffer is non-linear; it is linearised with the
near/far planes. The projection matrix is built from the intrinsics (pixel centres at integer
coordinates, as OpenCV has them), so a 3D point projects with K exactly where it is rendered.

Lazy frames: ``SimCamera.snapshot()`` records the scene's state now (every object's pose, the arm's joint
positions; microseconds) and renders it on first access of ``color``/``depth``, on a ``RenderMirror``: a second
DIRECT PyBullet client holding copies of the same bodies, posed from the snapshot. The physics client is only
read, so physics is the same with or without snapshots, and the images are bit-identical to what ``read()``
would have given at the snapshot's time (``tests/drivers/test_sim_speed.py`` checks both).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pybullet as p

from drivers import profile
from drivers.interface import CameraIntrinsics, RGBDFrame
from drivers.pybullet.spec import CameraSpec


def camera_pose(spec: CameraSpec) -> np.ndarray:
    """4x4 camera-to-base transform (OpenCV camera frame) from position / look-at / up."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (spec.position, spec.look_at, spec.up))
    z = target - eye
    if np.linalg.norm(z) < 1e-9:
        raise ValueError(f"camera {spec.name}: look_at {target.tolist()} is its position {eye.tolist()}: no "
                         f"viewing direction")
    z /= np.linalg.norm(z)
    if np.linalg.norm(up) < 1e-9:
        raise ValueError(f"camera {spec.name}: up {up.tolist()} must be a non-zero direction")
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9 * np.linalg.norm(up):
        raise ValueError(f"camera {spec.name}: up {up.tolist()} is parallel to the viewing direction "
                         f"{z.round(4).tolist()}")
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


@dataclass(frozen=True)
class SceneState:
    """What a render needs of the physics client at one moment: the mirror's log position, the arm's movable
    joint positions (m or rad, in ``RenderMirror.arm_joints`` order) and each object's base pose
    (position (m), quaternion xyzw) by physics body id."""

    log_index: int
    arm_q: tuple[float, ...]
    poses: dict[int, tuple[tuple[float, float, float], tuple[float, float, float, float]]]


class RenderMirror:
    """A render-only copy of a simulated cell on its own DIRECT PyBullet client.

    ``build(client)`` creates the static scene and the arm in a client exactly as the cell did in its own
    (same calls, same order) and returns the arm's body id. The cell reports every object it creates or
    removes (``object_added``/``object_removed``, with the arguments it passed to ``create_object``); the
    mirror replays that log in order, so its bodies, their visual shapes and the renderer's internal order are
    the physics client's. The mirror's client starts on the first render. Rendering a snapshot older than the
    mirror's current log position (a body was added or removed since) rebuilds the mirror from the start of
    the log (slow, rare: only when frames are rendered out of order across a change of the object set).
    """

    def __init__(self, build: Callable[[int], int], arm_joints: list[int],
                 create: Callable[..., int]):
        self._build, self.arm_joints, self._create = build, list(arm_joints), create
        self._log: list[tuple] = []
        self._client: int | None = None
        self._arm = -1
        self._applied = 0  # log entries applied to the mirror's client
        self._ids: dict[int, int] = {}  # physics body id -> mirror body id
        self.rebuilds = 0  # how often an out-of-order render rebuilt the mirror

    # ------------------------------------------------------------ the cell's reports
    def object_added(self, body: int, name: str, position, orientation, rgba) -> None:
        self._log.append(("add", body, name, tuple(position), tuple(orientation), tuple(rgba)))

    def object_removed(self, body: int) -> None:
        self._log.append(("remove", body))

    # ------------------------------------------------------------ capture and render
    def capture(self, client: int, arm: int, objects) -> SceneState:
        """The state of the physics ``client`` now (read only: nothing there changes)."""
        q = tuple(s[0] for s in p.getJointStates(arm, self.arm_joints, physicsClientId=client))
        poses = {b: p.getBasePositionAndOrientation(b, physicsClientId=client) for b in objects}
        return SceneState(len(self._log), q, poses)

    def render(self, state: SceneState, width: int, height: int, view, proj) -> tuple:
        """``getCameraImage``'s (rgba, depth buffer) of ``state`` on the mirror (TinyRenderer)."""
        if self._client is not None and not p.isConnected(self._client):
            raise RuntimeError("the render mirror's PyBullet client was closed")
        if self._client is None or self._applied > state.log_index:
            self._start()
        c = self._client
        for op in self._log[self._applied:state.log_index]:
            if op[0] == "add":
                _, body, name, pos, orn, rgba = op
                self._ids[body] = self._create(c, name, list(pos), orn, list(rgba))
            else:
                p.removeBody(self._ids.pop(op[1]), physicsClientId=c)
        self._applied = state.log_index
        if set(self._ids) != set(state.poses):
            raise RuntimeError(f"render mirror out of step: it holds bodies {sorted(self._ids)}, the snapshot "
                               f"{sorted(state.poses)}")
        for body, (pos, orn) in state.poses.items():
            p.resetBasePositionAndOrientation(self._ids[body], pos, orn, physicsClientId=c)
        for j, q in zip(self.arm_joints, state.arm_q, strict=True):
            p.resetJointState(self._arm, j, q, physicsClientId=c)
        _, _, rgba, zbuf, _ = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER,
                                               physicsClientId=c)
        return rgba, zbuf

    def _start(self) -> None:
        if self._client is not None:
            p.disconnect(self._client)
            self.rebuilds += 1
        self._client = p.connect(p.DIRECT)
        self._arm = self._build(self._client)
        self._applied, self._ids = 0, {}

    def close(self) -> None:
        if self._client is not None and p.isConnected(self._client):
            p.disconnect(self._client)


class SimCamera:
    """Implements ``drivers.interface.RGBDCamera``; ``read()`` renders the scene at the current sim time.

    ``snapshot()`` (with a ``mirror`` and a ``capture`` callable returning the cell's ``SceneState``, as
    ``SimCell`` gives them) returns a ``LazyFrame`` rendered when first looked at.
    """

    def __init__(self, client: int, spec: CameraSpec, clock, rng: np.random.Generator, noise: bool = False,
                 mirror: RenderMirror | None = None, capture: Callable[[], SceneState] | None = None):
        self._c, self.spec, self._clock, self._rng, self.noise = client, spec, clock, rng, noise
        self._mirror, self._capture = mirror, capture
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
        prof = profile.ACTIVE
        if prof is not None:
            c0, w0 = time.thread_time(), time.perf_counter()
        _, _, rgba, zbuf, _ = p.getCameraImage(s.width, s.height, self._view, self._proj,
                                               renderer=p.ER_TINY_RENDERER, physicsClientId=self._c)
        frame = self._frame(rgba, zbuf, float(self._clock()))
        if prof is not None:
            c1 = time.thread_time()
            prof.add("render", time.perf_counter() - w0, c1 - c0)
        return frame

    def snapshot(self) -> LazyFrame:
        """A frame of the scene as it is now, rendered on first access of its ``color`` or ``depth``.

        Its images are bit-identical to what ``read()`` would return now, however much later they are rendered.
        With camera noise on, the noise is drawn from the camera's generator when the frame is rendered, not
        now: with snapshots the draws happen in render order, so a seeded run draws different noise than with
        eager ``read()`` calls (and none at all for frames never looked at). Without a mirror (a camera built
        outside ``SimCell``) the frame is rendered now, as by ``read()``.
        """
        t = float(self._clock())
        if self._mirror is None or self._capture is None:
            return LazyFrame(self, None, t, self.read())
        prof = profile.ACTIVE
        w0 = time.perf_counter() if prof is not None else 0.0
        frame = LazyFrame(self, self._capture(), t)
        if prof is not None:
            prof.add("snapshot", time.perf_counter() - w0)
        return frame

    def _render_state(self, state: SceneState) -> tuple:
        s = self.spec
        return self._mirror.render(state, s.width, s.height, self._view, self._proj)

    def _frame(self, rgba, zbuf, timestamp: float) -> RGBDFrame:
        s = self.spec
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(s.height, s.width, 4)[:, :, :3].copy()
        zbuf = np.asarray(zbuf, dtype=np.float64).reshape(s.height, s.width)
        depth = s.far * s.near / (s.far - (s.far - s.near) * zbuf)
        depth[zbuf >= 1.0 - 1e-7] = 0.0  # nothing rendered: invalid, as on a RealSense
        if self.noise:
            valid = depth > 0
            depth[valid] += self._rng.normal(0.0, 1.0, valid.sum()) * s.depth_noise * depth[valid] ** 2
            if s.pixel_noise > 0:
                rgb = np.clip(rgb + self._rng.normal(0.0, s.pixel_noise, rgb.shape), 0, 255).astype(np.uint8)
        return RGBDFrame(color=rgb, depth=depth.astype(np.float32), timestamp=timestamp)


class LazyFrame:
    """An ``RGBDFrame``-like capture (``color``, ``depth``, ``timestamp``) from ``SimCamera.snapshot()``.

    ``timestamp`` (s of simulated time) is the snapshot's. The first access of ``color`` or ``depth`` renders
    both (one TinyRenderer pass on the cell's ``RenderMirror``); ``rendered`` says whether that happened;
    ``frame()`` returns the plain ``RGBDFrame``. The cell must still be open when the frame is first looked at.
    """

    __slots__ = ("_camera", "_frame", "_state", "timestamp")

    def __init__(self, camera: SimCamera, state: SceneState | None, timestamp: float,
                 frame: RGBDFrame | None = None):
        self._camera, self._state, self.timestamp, self._frame = camera, state, timestamp, frame

    @property
    def rendered(self) -> bool:
        return self._frame is not None

    def frame(self) -> RGBDFrame:
        if self._frame is None:
            prof = profile.ACTIVE
            if prof is not None:
                c0, w0 = time.thread_time(), time.perf_counter()
            rgba, zbuf = self._camera._render_state(self._state)
            self._frame = self._camera._frame(rgba, zbuf, self.timestamp)
            self._state = None
            if prof is not None:
                c1 = time.thread_time()
                prof.add("render", time.perf_counter() - w0, c1 - c0)
        return self._frame

    @property
    def color(self) -> np.ndarray:
        """H x W x 3 uint8 RGB."""
        return self.frame().color

    @property
    def depth(self) -> np.ndarray:
        """H x W float32 depth along the optical axis (m); 0 where invalid."""
        return self.frame().depth
