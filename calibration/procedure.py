"""The automatic data collection: choose poses, move, settle, capture, record, solve, write the file.

It works over the ``drivers.interface`` contracts only (robot control + receive, an RGB-D camera), so the
same code drives the simulator and a real UR5 + RealSense.

Pose selection (``select_poses``): candidate board poses are drawn in the camera's view from a rough
prior of the camera pose (the cell file's nominal pose): a pixel inside the image, a distance along the
optical axis, the board facing the camera, then tilted up to ``max_tilt`` about a random axis in the
board's plane and turned up to ``max_roll`` about its normal (so the relative rotations turn about
non-parallel axes). Each candidate becomes a TCP pose through the board's nominal mount, goes through
``planning.kinematics.ik_all``, and is kept if it is inside the joint limits, its whole board projects
inside the image, and the arm (link capsules along the kinematic chain, the gripper and the plate) keeps
``clearance`` from the floor and from every keep-out box (bin walls, target boxes). All kept poses use
one IK branch family (the most common), so moves between them are short; ``n_poses`` are picked by
farthest-point sampling over image position, distance and orientation, ordered by a nearest-neighbour
tour in joint space, and every joint-space move between consecutive poses (from and back to the start)
is checked against the same collision model at 0.02 rad steps.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from calibration.calibration_file import CameraCalibration
from calibration.errors import BoardNotFound, CalibrationError
from calibration.solve import (
    DepthResult,
    HandEyeResult,
    inv,
    pose_difference,
    pose_from_ur,
    rigid,
    solve_charuco,
    solve_depth,
)
from calibration.targets import BoardDetection, BoardMount, CharucoBoardSpec, detect_board, project
from drivers.interface import CameraIntrinsics
from planning.kinematics import ArmModel, fk, fk_frames, ik_all, wrap_to_limits

# the kinematic chain's frame origins, base to TCP; consecutive ones bound a link (capsule radius, m)
CHAIN = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link",
         "tool0", "tcp")
LINK_RADII = (0.075, 0.07, 0.06, 0.05, 0.05, 0.045, 0.05)  # UR5 link radii plus the gripper body's half width
CAPSULE_STEP = 0.03  # m between check points along a link
PATH_STEP = 0.02  # rad: largest joint change between collision checks along a joint-space move
METHODS = ("charuco", "depth")


# ----------------------------------------------------------------------------------------------------
# Configuration
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class KeepOut:
    """An axis-aligned box the arm must not enter (m, base frame)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    name: str = ""

    def __post_init__(self) -> None:
        if len(self.lo) != 3 or len(self.hi) != 3 or not np.all(np.isfinite([*self.lo, *self.hi])):
            raise ValueError(f"KeepOut {self.name!r}: lo and hi must be 3 finite values")
        if np.any(np.asarray(self.hi) < np.asarray(self.lo)):
            raise ValueError(f"KeepOut {self.name!r}: hi {self.hi} must be >= lo {self.lo}")


@dataclass(frozen=True)
class CalibrationScene:
    """What the arm must avoid while calibrating: the floor (table top) and keep-out boxes; ``clearance`` (m)."""

    floor_z: float
    keep_out: tuple[KeepOut, ...] = ()
    clearance: float = 0.05
    camera_clearance: float = 0.35  # m kept between any part of the arm and the camera's prior position

    def __post_init__(self) -> None:
        if not (np.isfinite(self.floor_z) and np.isfinite(self.clearance) and self.clearance >= 0):
            raise ValueError(f"CalibrationScene: floor_z and clearance (>= 0) must be finite, got {self}")


@dataclass(frozen=True)
class PoseSelection:
    """How poses are chosen. Distances in metres along the optical axis, angles in degrees."""

    n_poses: int = 20
    depth_range: tuple[float, float] = (0.55, 1.1)
    max_tilt_deg: float = 35.0
    max_roll_deg: float = 60.0
    image_margin: float = 12.0  # px kept between the board's outline and the image border
    n_candidates: int = 800
    seed: int = 0

    def __post_init__(self) -> None:
        if self.n_poses < 3:
            raise ValueError(f"PoseSelection.n_poses must be >= 3 (hand-eye needs 3 views), got {self.n_poses}")
        lo, hi = self.depth_range
        if not (0 < lo < hi and np.isfinite(hi)):
            raise ValueError(f"PoseSelection.depth_range must be 0 < near < far, got {self.depth_range}")
        if not (0 <= self.max_tilt_deg < 80 and 0 <= self.max_roll_deg <= 180):
            raise ValueError("PoseSelection: max_tilt_deg must be in [0, 80), max_roll_deg in [0, 180]")
        if self.n_candidates < self.n_poses:
            raise ValueError("PoseSelection.n_candidates must be >= n_poses")


@dataclass(frozen=True)
class Motion:
    """moveJ speed (rad/s) and acceleration (rad/s^2); settle time (s) before a capture."""

    speed: float = 1.0
    acceleration: float = 1.2
    settle: float = 0.3
    max_settled_speed: float = 1e-3  # rad/s: a capture waits until every joint is slower than this

    def __post_init__(self) -> None:
        if not (self.speed > 0 and self.acceleration > 0 and self.settle >= 0):
            raise ValueError(f"Motion: speed, acceleration must be > 0 and settle >= 0, got {self}")


# ----------------------------------------------------------------------------------------------------
# Collision model and pose candidates
# ----------------------------------------------------------------------------------------------------


def _plate_points(T_tcp: np.ndarray, spec: CharucoBoardSpec, mount: BoardMount) -> np.ndarray:
    """The plate's four face corners in the base frame (m)."""
    w, h = spec.plate_size
    B = T_tcp @ mount.board_in_tcp(spec)
    m = spec.margin
    pts = np.array([[-m, -m, 0], [w - m, -m, 0], [w - m, h - m, 0], [-m, h - m, 0]], dtype=float)
    return pts @ B[:3, :3].T + B[:3, 3]


def clearance(arm: ArmModel, q: np.ndarray, scene: CalibrationScene, spec: CharucoBoardSpec, mount: BoardMount,
              camera_position: np.ndarray | None = None) -> float:
    """Smallest distance (m) between the arm model (capsules, plate corners) and the floor / keep-out boxes,
    less ``scene.clearance`` margins: >= 0 means collision-free with the margin. Negative means too close."""
    frames = fk_frames(arm, q, CHAIN)
    pts, radii = [], []
    for k, r in enumerate(LINK_RADII):
        a, b = frames[k], frames[k + 1]
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / CAPSULE_STEP)) + 1)
        pts.append(a + np.linspace(0, 1, n)[:, None] * (b - a))
        radii.append(np.full(n, r))
    plate = _plate_points(fk(arm, q), spec, mount)
    pts.append(plate)
    radii.append(np.full(len(plate), 0.01))
    P, rad = np.vstack(pts), np.concatenate(radii)
    # the shoulder sits on its base: only links from the elbow outwards are checked against the floor
    far = np.linalg.norm(P[:, :2], axis=1) > 0.12
    gaps = [np.min((P[far, 2] - rad[far]) - scene.floor_z)] if far.any() else []
    if scene.keep_out:
        lo = np.array([k.lo for k in scene.keep_out])[:, None, :]  # boxes x 1 x 3
        hi = np.array([k.hi for k in scene.keep_out])[:, None, :]
        d = np.maximum(np.maximum(lo - P, P - hi), 0.0)  # boxes x points x 3: distance to each box, 0 inside
        depth_inside = np.min(np.minimum(P - lo, hi - P), axis=2)  # > 0 inside: how deep
        dist = np.where(depth_inside > 0, -depth_inside, np.linalg.norm(d, axis=2))
        gaps.append(np.min(dist - rad))
    out = float(min(gaps)) - scene.clearance if gaps else float("inf")
    if camera_position is not None:
        cam_gap = float(np.min(np.linalg.norm(P - camera_position, axis=1) - rad)) - scene.camera_clearance
        out = min(out, cam_gap)
    return out


def path_is_clear(arm: ArmModel, q0: np.ndarray, q1: np.ndarray, scene: CalibrationScene, spec: CharucoBoardSpec,
                  mount: BoardMount, camera_position: np.ndarray | None = None) -> bool:
    """True if the straight joint-space move q0 -> q1 (what moveJ does) keeps the clearance throughout."""
    n = max(2, int(np.ceil(np.max(np.abs(q1 - q0)) / PATH_STEP)) + 1)
    return all(clearance(arm, q0 + s * (q1 - q0), scene, spec, mount, camera_position) >= 0
               for s in np.linspace(0, 1, n))


def _branch_key(arm: ArmModel, q: np.ndarray) -> tuple[int, int, int]:
    """(shoulder side, elbow up/down, wrist flip) of a configuration: which of the 8 IK branches it is on."""
    w = fk_frames(arm, q, ("wrist_1_link",))[0]
    shoulder = int(np.sign(np.cos(q[0]) * w[0] + np.sin(q[0]) * w[1]) or 1)
    return shoulder, int(np.sign(q[2]) or 1), int(np.sign(np.sin(q[4])) or 1)


@dataclass
class Candidate:
    q: np.ndarray
    T_tcp: np.ndarray
    feature: np.ndarray
    branch: tuple[int, int, int]
    margin: float


def _board_rotation_toward(ray: np.ndarray, cam_R: np.ndarray) -> np.ndarray:
    """Board frame rotation facing the camera: z along the ray (away from it), x near the camera's x."""
    z = ray / np.linalg.norm(ray)
    x = cam_R[:, 0] - z * (cam_R[:, 0] @ z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _in_image(uv: np.ndarray, K: CameraIntrinsics, margin: float) -> bool:
    return bool(np.all(uv[:, 0] >= margin) and np.all(uv[:, 0] <= K.width - 1 - margin)
                and np.all(uv[:, 1] >= margin) and np.all(uv[:, 1] <= K.height - 1 - margin))


def candidate_poses(arm: ArmModel, camera_prior: np.ndarray, K: CameraIntrinsics, spec: CharucoBoardSpec,
                    mount: BoardMount, scene: CalibrationScene, q_start: np.ndarray,
                    cfg: PoseSelection) -> list[Candidate]:
    """Reachable, collision-free TCP poses that show the whole board to the camera (prior pose)."""
    rng = np.random.default_rng(cfg.seed)
    Km = K.matrix
    Kinv = np.linalg.inv(Km)
    Rc, cam = camera_prior[:3, :3], camera_prior[:3, 3]
    B = mount.board_in_tcp(spec)
    outline = np.array([[0, 0, 0], [spec.size[0], 0, 0], [spec.size[0], spec.size[1], 0], [0, spec.size[1], 0]])
    max_tilt, max_roll = np.deg2rad(cfg.max_tilt_deg), np.deg2rad(cfg.max_roll_deg)
    lo, hi = cfg.depth_range
    out: list[Candidate] = []
    for _ in range(cfg.n_candidates):
        uv = rng.uniform([0.1 * K.width, 0.1 * K.height], [0.9 * K.width, 0.9 * K.height])
        D = rng.uniform(lo, hi)
        p_cam = D * (Kinv @ np.array([uv[0], uv[1], 1.0]))
        centre = Rc @ p_cam + cam
        R0 = _board_rotation_toward(centre - cam, Rc)
        tilt, phi, roll = max_tilt * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi), rng.uniform(-max_roll, max_roll)
        rv = np.array([np.cos(phi), np.sin(phi), 0.0]) * tilt
        R_rel = cv2.Rodrigues(rv)[0] @ cv2.Rodrigues(np.array([0.0, 0.0, roll]))[0]
        Rb = R0 @ R_rel
        T_board = rigid(Rb, centre - Rb @ spec.centre)
        T_cam_board = inv(camera_prior) @ T_board
        if not _in_image(project(outline, T_cam_board, Km), K, cfg.image_margin):
            continue
        T_tcp = T_board @ inv(B)
        feature = np.array([uv[0] / K.width, uv[1] / K.height, (D - lo) / (hi - lo),
                            *(cv2.Rodrigues(R_rel)[0].reshape(3) / max(max_tilt, max_roll, 1e-9))])
        for q in ik_all(arm, T_tcp, seed=q_start):
            m = clearance(arm, q, scene, spec, mount, cam)
            if m >= 0:
                out.append(Candidate(q=q, T_tcp=T_tcp, feature=feature, branch=_branch_key(arm, q), margin=m))
    return out


def _farthest_points(features: np.ndarray, n: int, start: int) -> list[int]:
    chosen = [start]
    d = np.linalg.norm(features - features[start], axis=1)
    while len(chosen) < min(n, len(features)):
        k = int(np.argmax(d))
        if d[k] <= 0:
            break
        chosen.append(k)
        d = np.minimum(d, np.linalg.norm(features - features[k], axis=1))
    return chosen


def select_poses(arm: ArmModel, camera_prior: np.ndarray, K: CameraIntrinsics, spec: CharucoBoardSpec,
                 mount: BoardMount, scene: CalibrationScene, q_start, cfg: PoseSelection = PoseSelection()
                 ) -> list[np.ndarray]:
    """``cfg.n_poses`` joint configurations (rad), in visiting order, each reachable by a clear moveJ from the
    previous one (the first from ``q_start``; the last can return to ``q_start``).

    Raises:
        CalibrationError: too few feasible poses (the camera prior, the scene or the depth range is off).
    """
    q_start = np.asarray(q_start, dtype=float)
    cands = candidate_poses(arm, camera_prior, K, spec, mount, scene, q_start, cfg)
    if not cands:
        raise CalibrationError("no reachable, collision-free pose shows the whole board to the camera: check the "
                               "camera's nominal pose in the cell file and the depth range")
    keys = [c.branch for c in cands]
    family = max(set(keys), key=keys.count)
    cands = [c for c in cands if c.branch == family]
    Q = np.array([c.q for c in cands])
    ref = Q[np.argmin(np.linalg.norm(Q - np.median(Q, axis=0), axis=1))]
    Q, valid = wrap_to_limits(Q, ref, arm.q_min, arm.q_max)
    cands = [Candidate(q=Q[i], T_tcp=c.T_tcp, feature=c.feature, branch=c.branch, margin=c.margin)
             for i, c in enumerate(cands) if valid[i]]
    feats = np.array([c.feature for c in cands])
    centre = int(np.argmin(np.linalg.norm(feats[:, :3] - [0.5, 0.5, 0.5], axis=1) + 0.3 * np.linalg.norm(
        feats[:, 3:], axis=1)))
    cam = camera_prior[:3, 3]
    order = [cands[i] for i in _farthest_points(feats, 3 * cfg.n_poses, centre)]
    # the n best-spread poses, visited in a nearest-neighbour tour; a pose no clear move reaches is replaced by
    # the next best-spread spare
    remaining, spares = order[:cfg.n_poses], order[cfg.n_poses:]
    tour: list[np.ndarray] = []
    q = q_start
    while remaining:
        remaining.sort(key=lambda c: float(np.max(np.abs(c.q - q))))
        for k, c in enumerate(remaining):
            if path_is_clear(arm, q, c.q, scene, spec, mount, cam):
                tour.append(c.q)
                q = c.q
                remaining.pop(k)
                break
        else:
            remaining.pop(0)  # unreachable from here by a clear move: drop the nearest, take a spare
            if spares:
                remaining.append(spares.pop(0))
    while tour and not path_is_clear(arm, tour[-1], q_start, scene, spec, mount, cam):
        tour.pop()
    if len(tour) < min(cfg.n_poses, 6):
        raise CalibrationError(f"only {len(tour)} poses with clear moves between them were found (wanted "
                               f"{cfg.n_poses}) among {len(cands)} feasible candidates: is the start configuration "
                               f"clear of the scene, and is the camera's nominal pose right?")
    return tour


# ----------------------------------------------------------------------------------------------------
# Data collection
# ----------------------------------------------------------------------------------------------------


@dataclass(eq=False)
class CalibrationView:
    """One capture: the joint angles and TCP pose (base frame) at rest, the images and what was detected."""

    q: np.ndarray
    T_base_tcp: np.ndarray
    color: np.ndarray
    depth: np.ndarray
    timestamp: float
    detection: BoardDetection | None = None
    failure: str | None = None


def _sleep(robot, seconds: float) -> None:
    """Let ``seconds`` pass in the robot's clock (the simulator advances; a real controller waits)."""
    for _ in range(int(np.ceil(seconds / robot.getStepTime()))):
        robot.waitPeriod(robot.initPeriod())


def _settle(robot, motion: Motion, timeout: float = 3.0) -> None:
    _sleep(robot, motion.settle)
    waited = motion.settle
    while np.max(np.abs(robot.getActualQd())) > motion.max_settled_speed and waited < timeout:
        _sleep(robot, 0.05)
        waited += 0.05


def collect(robot, camera, spec: CharucoBoardSpec, qs: Sequence[np.ndarray], motion: Motion = Motion(),
            q_return=None, progress: Callable[[int, int, CalibrationView], None] | None = None
            ) -> list[CalibrationView]:
    """Visit ``qs`` with moveJ, settle, capture an RGB-D frame and the TCP pose, detect the board.

    ``robot`` meets ``drivers.interface.RobotControl`` and ``RobotReceive``; ``camera`` ``RGBDCamera``.
    A view where the board is not found is kept with ``failure`` set. The arm returns to ``q_return``.
    """
    views = []
    for i, q in enumerate(qs):
        robot.moveJ(np.asarray(q, dtype=float).tolist(), motion.speed, motion.acceleration)
        _settle(robot, motion)
        frame = camera.read()
        T = pose_from_ur(robot.getActualTCPPose())
        view = CalibrationView(q=np.array(robot.getActualQ()), T_base_tcp=T, color=frame.color,
                               depth=frame.depth, timestamp=frame.timestamp)
        try:
            view.detection = detect_board(frame.color, spec)
        except BoardNotFound as e:
            view.failure = str(e)
        views.append(view)
        if progress:
            progress(i, len(qs), view)
    if q_return is not None:
        robot.moveJ(np.asarray(q_return, dtype=float).tolist(), motion.speed, motion.acceleration)
    return views


# ----------------------------------------------------------------------------------------------------
# The board centre from depth (the paper's measurement)
# ----------------------------------------------------------------------------------------------------


def centre_pixel(det: BoardDetection, spec: CharucoBoardSpec) -> np.ndarray:
    """The board centre's pixel (u, v): the plane homography of all detected corners applied to the centre."""
    H, _ = cv2.findHomography(det.object_points[:, :2], det.image_points, 0)
    if H is None:
        raise BoardNotFound("no homography from the detected corners")
    c = H @ np.array([spec.centre[0], spec.centre[1], 1.0])
    return c[:2] / c[2]


def centre_from_depth(depth: np.ndarray, uv: np.ndarray, K: np.ndarray, radius: int = 5) -> np.ndarray:
    """3D point (camera frame, m, at the camera's depth scale) of pixel ``uv`` on the board plane.

    The depth pixels of a (2 radius + 1)^2 window around ``uv`` (all on the plate) are back-projected
    and a plane is fitted to them by least squares; the ray through ``uv`` meets that plane. This
    averages the sensor noise over ~100 pixels where the authors read one pixel.
    """
    Kinv = np.linalg.inv(K)
    u0, v0 = int(round(uv[0])), int(round(uv[1]))
    h, w = depth.shape
    if not (radius <= u0 < w - radius and radius <= v0 < h - radius):
        raise BoardNotFound(f"board centre pixel {np.round(uv, 1).tolist()} is too close to the image border")
    vs, us = np.mgrid[v0 - radius:v0 + radius + 1, u0 - radius:u0 + radius + 1]
    z = depth[vs, us].astype(float).ravel()
    ok = np.isfinite(z) & (z > 0)
    if ok.sum() < 10:
        raise BoardNotFound(f"no valid depth around the board centre pixel {np.round(uv, 1).tolist()}")
    rays = (Kinv @ np.vstack([us.ravel()[ok], vs.ravel()[ok], np.ones(ok.sum())])).T
    P = rays * z[ok, None]
    c = P.mean(axis=0)
    n = np.linalg.svd(P - c)[2][2]
    ray = Kinv @ np.array([uv[0], uv[1], 1.0])
    return ray * (n @ c) / (n @ ray)


# ----------------------------------------------------------------------------------------------------
# Solving and the outcome
# ----------------------------------------------------------------------------------------------------


@dataclass
class MethodOutcome:
    """One method's estimate with its figures; ``translation_error`` (m) and ``rotation_error`` (rad) are
    against the truth when it is known (simulator), else None."""

    method: str
    camera_to_base: np.ndarray
    depth_scale: float
    reprojection_rms: float  # px
    held_out: float  # charuco: px (leave-one-out reprojection); depth: m (leave-one-out 3D residual)
    held_out_unit: str
    residuals: dict
    translation_error: float | None = None
    rotation_error: float | None = None

    def calibration(self, camera: str, intrinsics: CameraIntrinsics) -> CameraCalibration:
        res = dict(self.residuals)
        if self.translation_error is not None:
            res["truth_translation_error_m"] = self.translation_error
            res["truth_rotation_error_rad"] = self.rotation_error
        return CameraCalibration(camera=camera, method=self.method, intrinsics=intrinsics,
                                 camera_to_base=self.camera_to_base, depth_scale=self.depth_scale, residuals=res)


@dataclass
class CalibrationOutcome:
    camera: str
    intrinsics: CameraIntrinsics
    views: list[CalibrationView]
    results: dict[str, MethodOutcome] = field(default_factory=dict)
    failures: dict[str, str] = field(default_factory=dict)

    @property
    def used_views(self) -> int:
        return sum(v.detection is not None for v in self.views)


def solve_views(views: Sequence[CalibrationView], K: CameraIntrinsics, spec: CharucoBoardSpec, mount: BoardMount,
                methods: Sequence[str] = METHODS, truth: np.ndarray | None = None,
                camera: str = "camera") -> CalibrationOutcome:
    """Run the requested methods on the views where the board was found.

    A method that fails is reported in ``failures``; if every method fails the first error is raised.
    """
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"unknown calibration method {m!r}; known: {METHODS}")
    good = [v for v in views if v.detection is not None]
    out = CalibrationOutcome(camera=camera, intrinsics=K, views=list(views))
    if len(good) < 3:
        reasons = "; ".join(sorted({v.failure for v in views if v.failure})) or "no views"
        raise BoardNotFound(f"the board was found in {len(good)} of {len(views)} views (need 3): {reasons}")
    Km = K.matrix
    errors: list[Exception] = []
    for m in methods:
        try:
            if m == "charuco":
                r: HandEyeResult | DepthResult = solve_charuco([v.T_base_tcp for v in good],
                                                               [v.detection for v in good], Km)
                mo = MethodOutcome("charuco", r.camera_to_base, 1.0, r.reprojection_rms, r.held_out_rms, "px",
                                   r.residuals())
            else:
                pix, cam_pts, base_pts = [], [], []
                c_tcp = mount.centre_in_tcp()
                for v in good:
                    try:
                        uv = centre_pixel(v.detection, spec)
                        p = centre_from_depth(v.depth, uv, Km)
                    except BoardNotFound:
                        continue
                    pix.append(uv)
                    cam_pts.append(p)
                    base_pts.append(v.T_base_tcp[:3, :3] @ c_tcp + v.T_base_tcp[:3, 3])
                r = solve_depth(np.array(cam_pts), np.array(base_pts), Km, np.array(pix))
                mo = MethodOutcome("depth", r.camera_to_base, r.depth_scale, r.reprojection_rms, r.held_out_rms, "m",
                                   r.residuals())
        except CalibrationError as e:
            out.failures[m] = str(e)
            errors.append(e)
            continue
        if truth is not None:
            mo.translation_error, mo.rotation_error = pose_difference(mo.camera_to_base, truth)
        out.results[m] = mo
    if not out.results:
        raise errors[0]
    return out


def calibrate(robot, camera, arm: ArmModel, spec: CharucoBoardSpec, mount: BoardMount, scene: CalibrationScene,
              camera_prior: np.ndarray, selection: PoseSelection = PoseSelection(), motion: Motion = Motion(),
              methods: Sequence[str] = METHODS, truth: np.ndarray | None = None, camera_name: str = "camera",
              progress=None) -> CalibrationOutcome:
    """The whole procedure: select poses from the current configuration, collect, solve.

    ``camera_prior``: a rough camera-to-base pose (the cell file's nominal one) used only to aim the board.
    ``truth``: the true camera-to-base pose when known (simulator), for the error figures.
    """
    q0 = np.array(robot.getActualQ())
    qs = select_poses(arm, camera_prior, camera.intrinsics, spec, mount, scene, q0, selection)
    views = collect(robot, camera, spec, qs, motion, q_return=q0, progress=progress)
    return solve_views(views, camera.intrinsics, spec, mount, methods, truth, camera_name)
