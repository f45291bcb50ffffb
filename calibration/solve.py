"""Solvers: eye-to-hand ChArUco hand-eye calibration and the paper's depth-based method.

Frames (all 4x4 homogeneous transforms, metres; ``T_a_b`` maps points from frame b into frame a):
    base    the robot base frame;
    tcp     the robot's tool centre point frame (``getActualTCPPose``);
    camera  the camera's optical frame, OpenCV convention (x right, y down, z forward);
    board   the ChArUco object frame (``calibration.targets``).
The camera is fixed in the cell (eye-to-hand) and the board is fixed on the gripper, so for every view i
    T_cam_board_i = inv(X) @ T_base_tcp_i @ Y,   X = T_base_cam (the unknown camera pose),
                                                 Y = T_tcp_board (the unknown board mount).

ChArUco method (``solve_charuco``): per-view board poses by PnP; ``cv2.calibrateHandEye`` with the
robot poses inverted (base -> gripper), which makes OpenCV's "camera-to-gripper" output the
camera-to-base pose; all five methods (Tsai, Park, Horaud, Andreff, Daniilidis) are run and the one
with the lowest leave-one-out reprojection error is kept; then X and Y are refined together by
Levenberg-Marquardt on the reprojection error of every detected corner in every view.

Depth method (``solve_depth``, the paper's [Zeng et al. 2018] procedure): the board centre is found in
the colour image and its 3D position in the camera frame is read from the depth image; the same point
in the base frame follows from the TCP pose and the board centre's known offset on the gripper. A rigid
transform (SVD, Kabsch) maps camera points to base points; the depth scale ``s`` (true depth = s x
measured) is found by a golden-section search minimising the rigid fit's residual.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from calibration.errors import CalibrationError, DegenerateMotion
from calibration.targets import BoardDetection, board_pose, project

HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
MIN_VIEWS = 3
MIN_ROTATION = np.deg2rad(5.0)  # relative rotations smaller than this carry no axis information
MIN_AXIS_SPREAD = np.deg2rad(10.0)  # rotation axes must differ by at least about this much
DEPTH_SCALE_BOUNDS = (0.8, 1.25)


# ----------------------------------------------------------------------------------------------------
# Small SE(3) helpers
# ----------------------------------------------------------------------------------------------------


def rigid(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.asarray(t, dtype=float).reshape(3)
    return T


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    return rigid(T[:3, :3].T, -T[:3, :3].T @ T[:3, 3])


def pose_from_ur(pose) -> np.ndarray:
    """4x4 from a ur_rtde pose [x, y, z, rx, ry, rz] (m, axis-angle rad)."""
    pose = np.asarray(pose, dtype=float).reshape(6)
    return rigid(cv2.Rodrigues(pose[3:])[0], pose[:3])


def rotation_angle(R: np.ndarray) -> float:
    """Angle (rad) of a 3x3 rotation (atan2 form: accurate near 0 and near pi)."""
    s = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.arctan2(s, (np.trace(R) - 1.0) / 2.0))


def pose_difference(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation error (m), rotation error (rad)) between two poses of the same frame."""
    dt = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    return dt, rotation_angle(T_est[:3, :3].T @ T_true[:3, :3])


def project_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation nearest (Frobenius) to a 3x3 matrix."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def mean_pose(Ts: Sequence[np.ndarray]) -> np.ndarray:
    """Chordal mean of rotations, arithmetic mean of translations."""
    return rigid(project_rotation(sum(T[:3, :3] for T in Ts)), np.mean([T[:3, 3] for T in Ts], axis=0))


def _exp(w: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(w, dtype=float).reshape(3, 1))[0]


# ----------------------------------------------------------------------------------------------------
# Checks on the input
# ----------------------------------------------------------------------------------------------------


def check_motion(T_base_tcp: Sequence[np.ndarray]) -> None:
    """Raise unless there are >= 3 poses whose relative rotations turn about at least two non-parallel axes.

    With every relative rotation about one axis direction, the hand-eye problem leaves the camera's
    position along that axis undetermined (Tsai & Lenz 1989); OpenCV would return a wrong answer silently.
    """
    n = len(T_base_tcp)
    if n < MIN_VIEWS:
        raise CalibrationError(f"need at least {MIN_VIEWS} views with the board detected, got {n}")
    axes = []
    for i in range(n):
        for j in range(i + 1, n):
            R = T_base_tcp[i][:3, :3].T @ T_base_tcp[j][:3, :3]
            rv = cv2.Rodrigues(R)[0].reshape(3)
            if np.linalg.norm(rv) >= MIN_ROTATION:
                axes.append(rv / np.linalg.norm(rv))
    if len(axes) < 2:
        raise DegenerateMotion(f"the gripper's orientation hardly changes between the {n} views (no relative "
                               f"rotation over {np.rad2deg(MIN_ROTATION):.0f} deg): vary it about two or more "
                               f"non-parallel axes")
    A = np.array(axes)
    ev = np.linalg.eigvalsh(A.T @ A / len(A))  # ascending; sign-agnostic axis spread
    spread = float(np.arcsin(np.sqrt(min(1.0, ev[1] / max(ev[2], 1e-300)))))
    if spread < MIN_AXIS_SPREAD / 2:
        raise DegenerateMotion(f"all relative rotations of the gripper are about (nearly) parallel axes (spread "
                               f"{np.rad2deg(spread):.2f} deg): the camera position along that axis is "
                               f"unobservable; rotate the gripper about at least two non-parallel axes")


# ----------------------------------------------------------------------------------------------------
# ChArUco hand-eye
# ----------------------------------------------------------------------------------------------------


@dataclass
class HandEyeResult:
    """The ChArUco eye-to-hand solution.

    Attributes:
        camera_to_base: X = T_base_cam (4x4).
        board_in_tcp: Y = T_tcp_board (4x4), the board's mount as estimated.
        method: the OpenCV hand-eye method that initialised the refinement.
        reprojection_rms: px, over every corner of every view, after refinement.
        held_out_rms: px, leave-one-out: each view predicted from a calibration without it.
        candidates: per OpenCV method, its held-out RMS (px) before refinement (None if it failed).
        n_views, n_corners: what went in.
    """

    camera_to_base: np.ndarray
    board_in_tcp: np.ndarray
    method: str
    reprojection_rms: float
    held_out_rms: float
    candidates: dict = field(default_factory=dict)
    n_views: int = 0
    n_corners: int = 0
    depth_scale: float = 1.0

    def residuals(self) -> dict:
        return {"reprojection_rms_px": self.reprojection_rms, "held_out_rms_px": self.held_out_rms,
                "hand_eye_method": self.method, "hand_eye_candidates_held_out_px": self.candidates,
                "views": self.n_views, "corners": self.n_corners,
                "board_in_tcp": self.board_in_tcp.tolist()}


def _board_in_tcp(X: np.ndarray, T_base_tcp: Sequence[np.ndarray], T_cam_board: Sequence[np.ndarray]) -> np.ndarray:
    return mean_pose([inv(Tb) @ X @ Tc for Tb, Tc in zip(T_base_tcp, T_cam_board, strict=True)])


def _hand_eye(T_base_tcp, T_cam_board, flag: int) -> np.ndarray:
    Tg = [inv(T) for T in T_base_tcp]  # eye-to-hand: base -> gripper
    R, t = cv2.calibrateHandEye([T[:3, :3] for T in Tg], [T[:3, 3].reshape(3, 1) for T in Tg],
                                [T[:3, :3] for T in T_cam_board], [T[:3, 3].reshape(3, 1) for T in T_cam_board],
                                method=flag)
    X = rigid(np.asarray(R, dtype=float), np.asarray(t, dtype=float).reshape(3))
    if not np.all(np.isfinite(X)):
        raise CalibrationError("calibrateHandEye returned a non-finite pose")
    X[:3, :3] = project_rotation(X[:3, :3])
    return X


def _residual_vector(X: np.ndarray, Y: np.ndarray, T_base_tcp, dets: Sequence[BoardDetection], K) -> np.ndarray:
    """Reprojection residuals (px, u and v interleaved) of every corner of every view, vectorised over views."""
    M = inv(X)[None] @ np.asarray(T_base_tcp) @ Y[None]  # views x 4 x 4: board -> camera
    obj = np.concatenate([d.object_points for d in dets])
    img = np.concatenate([d.image_points for d in dets])
    view = np.repeat(np.arange(len(dets)), [len(d) for d in dets])
    P = np.einsum("nij,nj->ni", M[view, :3, :3], obj) + M[view, :3, 3]
    uv = P[:, :2] / P[:, 2:3] @ np.asarray(K)[:2, :2].T + np.asarray(K)[:2, 2]
    return (uv - img).ravel()


def _rms(r: np.ndarray) -> float:
    return float(np.sqrt(np.mean(r.reshape(-1, 2) ** 2 @ np.ones(2)))) if r.size else float("nan")


def refine(X: np.ndarray, Y: np.ndarray, T_base_tcp, dets: Sequence[BoardDetection], K,
           iterations: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on all corners' reprojection error over X (camera pose) and Y (board mount).

    Parameters: rotation increments on the right (R <- R exp(w)) and additive translations; the Jacobian
    by central differences (12 columns, cheap: every evaluation is one vectorised projection).
    """
    K = np.asarray(K, dtype=float)

    def apply(X0, Y0, d):
        return (rigid(X0[:3, :3] @ _exp(d[0:3]), X0[:3, 3] + d[3:6]),
                rigid(Y0[:3, :3] @ _exp(d[6:9]), Y0[:3, 3] + d[9:12]))

    r = _residual_vector(X, Y, T_base_tcp, dets, K)
    cost = float(r @ r)
    lam = 1e-3
    h = np.array([1e-6] * 3 + [1e-6] * 3 + [1e-6] * 3 + [1e-6] * 3)
    for _ in range(iterations):
        J = np.empty((r.size, 12))
        for k in range(12):
            e = np.zeros(12)
            e[k] = h[k]
            rp = _residual_vector(*apply(X, Y, e), T_base_tcp, dets, K)
            rm = _residual_vector(*apply(X, Y, -e), T_base_tcp, dets, K)
            J[:, k] = (rp - rm) / (2 * h[k])
        A, g = J.T @ J, J.T @ r
        improved = False
        for _ in range(10):
            try:
                step = -np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            Xn, Yn = apply(X, Y, step)
            rn = _residual_vector(Xn, Yn, T_base_tcp, dets, K)
            cn = float(rn @ rn)
            if cn < cost:
                X, Y, r, lam, improved = Xn, Yn, rn, max(lam / 10, 1e-12), True
                done = cost - cn < 1e-14 * max(cost, 1e-300) or np.max(np.abs(step)) < 1e-13
                cost = cn
                break
            lam *= 10
        if not improved or done:
            break
    return X, Y


def _predict_rms(X, Y, T_base_tcp, dets, K) -> float:
    return _rms(_residual_vector(X, Y, T_base_tcp, dets, K))


def solve_charuco(T_base_tcp: Sequence[np.ndarray], detections: Sequence[BoardDetection], K: np.ndarray,
                  refine_held_out: bool = True) -> HandEyeResult:
    """Eye-to-hand calibration from robot poses (T_base_tcp, 4x4 each) and the board's detections in them.

    Raises:
        CalibrationError: fewer than 3 views; DegenerateMotion: rotations about parallel axes.
    """
    T_base_tcp = [np.asarray(T, dtype=float) for T in T_base_tcp]
    if len(T_base_tcp) != len(detections):
        raise CalibrationError(f"{len(T_base_tcp)} robot poses but {len(detections)} detections")
    check_motion(T_base_tcp)
    K = np.asarray(K, dtype=float)
    T_cam_board = [board_pose(d, K)[0] for d in detections]
    n = len(T_base_tcp)
    held_out: dict[str, float | None] = {}
    for name, flag in HAND_EYE_METHODS.items():
        errs = []
        try:
            for j in range(n):
                keep = [i for i in range(n) if i != j]
                Tb, Tc = [T_base_tcp[i] for i in keep], [T_cam_board[i] for i in keep]
                X = _hand_eye(Tb, Tc, flag)
                Y = _board_in_tcp(X, Tb, Tc)
                errs.append(_residual_vector(X, Y, [T_base_tcp[j]], [detections[j]], K))
            held_out[name] = _rms(np.concatenate(errs))
        except (cv2.error, CalibrationError, np.linalg.LinAlgError):
            held_out[name] = None
    valid = {k: v for k, v in held_out.items() if v is not None and np.isfinite(v)}
    if not valid:
        raise CalibrationError("every OpenCV hand-eye method failed on these views")
    best = min(valid, key=valid.get)
    X0 = _hand_eye(T_base_tcp, T_cam_board, HAND_EYE_METHODS[best])
    Y0 = _board_in_tcp(X0, T_base_tcp, T_cam_board)
    X, Y = refine(X0, Y0, T_base_tcp, detections, K)
    rms = _predict_rms(X, Y, T_base_tcp, detections, K)
    if refine_held_out:
        errs = []
        for j in range(n):
            keep = [i for i in range(n) if i != j]
            Tb, Tc, dk = [T_base_tcp[i] for i in keep], [T_cam_board[i] for i in keep], [detections[i] for i in keep]
            Xj = _hand_eye(Tb, Tc, HAND_EYE_METHODS[best])
            Xj, Yj = refine(Xj, _board_in_tcp(Xj, Tb, Tc), Tb, dk, K, iterations=15)
            errs.append(_residual_vector(Xj, Yj, [T_base_tcp[j]], [detections[j]], K))
        held = _rms(np.concatenate(errs))
    else:
        held = valid[best]
    return HandEyeResult(camera_to_base=X, board_in_tcp=Y, method=best, reprojection_rms=rms, held_out_rms=held,
                         candidates=held_out, n_views=n, n_corners=int(sum(len(d) for d in detections)))


# ----------------------------------------------------------------------------------------------------
# The paper's depth method
# ----------------------------------------------------------------------------------------------------


def kabsch(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The rigid transform T (4x4) minimising sum |R p_i + t - q_i|^2 (SVD; Arun et al. 1987)."""
    P, Q = np.asarray(P, dtype=float), np.asarray(Q, dtype=float)
    cp, cq = P.mean(axis=0), Q.mean(axis=0)
    H = (P - cp).T @ (Q - cq)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return rigid(R, cq - R @ cp)


def _fit_rms(T: np.ndarray, P: np.ndarray, Q: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((P @ T[:3, :3].T + T[:3, 3] - Q) ** 2, axis=1))))


def _scale_search(P: np.ndarray, Q: np.ndarray, bounds=DEPTH_SCALE_BOUNDS, tol: float = 1e-10) -> float:
    """Golden-section search for the depth scale s minimising the rigid-fit RMS of s P onto Q."""
    def f(s):
        return _fit_rms(kabsch(s * P, Q), s * P, Q)

    a, b = bounds
    g = (np.sqrt(5.0) - 1.0) / 2.0
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    while b - a > tol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    s = (a + b) / 2.0
    if min(s - bounds[0], bounds[1] - s) < 1e-6:
        raise CalibrationError(f"depth scale search hit its bound ({s:.4f} in {bounds}): the depth readings and "
                               f"the robot's positions disagree by more than a scale")
    return s


@dataclass
class DepthResult:
    """The paper's depth-based solution.

    Attributes:
        camera_to_base: 4x4 (camera frame at the true metric scale -> base).
        depth_scale: true depth = depth_scale x measured depth.
        fit_rms: m, 3D residual of the rigid fit over all views.
        held_out_rms: m, leave-one-out 3D residual (each view's centre predicted without it).
        reprojection_rms: px, the board centres (from the TCP poses) projected into the image vs detected.
    """

    camera_to_base: np.ndarray
    depth_scale: float
    fit_rms: float
    held_out_rms: float
    reprojection_rms: float
    n_views: int = 0

    def residuals(self) -> dict:
        return {"fit_rms_m": self.fit_rms, "held_out_rms_m": self.held_out_rms,
                "reprojection_rms_px": self.reprojection_rms, "views": self.n_views}


def check_points(points_base: np.ndarray) -> None:
    """Raise unless there are >= 3 board centres that do not lie on one line (within 5 mm)."""
    P = np.asarray(points_base, dtype=float)
    if len(P) < MIN_VIEWS:
        raise CalibrationError(f"need at least {MIN_VIEWS} views with the board centre measured, got {len(P)}")
    sv = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    if sv[1] / np.sqrt(len(P)) < 0.005:
        raise DegenerateMotion("the board centres lie (nearly) on one line: the rotation about it is undetermined; "
                               "spread the poses over the camera's view")


def solve_depth(centres_camera: np.ndarray, centres_base: np.ndarray, K: np.ndarray, pixels: np.ndarray,
                fixed_scale: float | None = None) -> DepthResult:
    """The paper's method from matched board centres.

    Args:
        centres_camera: (n, 3) board centres in the camera frame from the measured depth (m, unscaled).
        centres_base: (n, 3) the same centres in the base frame from the TCP poses and the mount (m).
        K: 3x3 camera matrix (for the reprojection figure).
        pixels: (n, 2) the detected centre pixels.
        fixed_scale: skip the search and use this depth scale.
    """
    P, Q = np.asarray(centres_camera, dtype=float), np.asarray(centres_base, dtype=float)
    if P.shape != Q.shape or P.ndim != 2 or P.shape[1] != 3:
        raise CalibrationError(f"centres must be matching (n, 3) arrays, got {P.shape} and {Q.shape}")
    check_points(Q)
    n = len(P)
    s = fixed_scale if fixed_scale is not None else _scale_search(P, Q)
    T = kabsch(s * P, Q)
    errs = []
    for j in range(n):
        keep = np.arange(n) != j
        sj = fixed_scale if fixed_scale is not None else _scale_search(P[keep], Q[keep], tol=1e-7)
        Tj = kabsch(sj * P[keep], Q[keep])
        errs.append(np.linalg.norm(sj * P[j] @ Tj[:3, :3].T + Tj[:3, 3] - Q[j]))
    pred = project(Q, inv(T), K)
    rep = float(np.sqrt(np.mean(np.sum((pred - np.asarray(pixels, dtype=float)) ** 2, axis=1))))
    return DepthResult(camera_to_base=T, depth_scale=float(s), fit_rms=_fit_rms(T, s * P, Q),
                       held_out_rms=float(np.sqrt(np.mean(np.square(errs)))), reprojection_rms=rep, n_views=n)
