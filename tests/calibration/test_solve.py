"""The solvers on synthetic correspondences: exact without noise, within the targets with noise, clear errors
on degenerate input."""

import cv2
import numpy as np
import pytest

from calibration.errors import CalibrationError, DegenerateMotion
from calibration.solve import (
    HAND_EYE_METHODS,
    _hand_eye,
    inv,
    pose_difference,
    rigid,
    solve_charuco,
    solve_depth,
)
from calibration.targets import BoardDetection, CharucoBoardSpec, project

SPEC = CharucoBoardSpec()
K = np.array([[616.0, 0.0, 320.0], [0.0, 616.0, 240.0], [0.0, 0.0, 1.0]])
D415_DEPTH_NOISE = 0.0015  # m at 1 m, growing with z^2 (as the simulator's noise model)


def _rot(rng, sigma):
    return cv2.Rodrigues(rng.normal(0.0, sigma, 3))[0]


def _scene(seed=0):
    rng = np.random.default_rng(seed)
    X = rigid(_rot(rng, 0.1) @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), [0.05, -1.4, 0.45])  # camera -> base
    Y = rigid(_rot(rng, 0.1) @ np.diag([1.0, -1, -1]), [-0.12, 0.08, 0.02])  # board -> TCP
    return rng, X, Y


def _views(rng, X, Y, n, pixel_noise=0.0, rot_sigma=0.35):
    """Board poses in front of the camera (0.6-1.0 m, facing it, tilted), and the TCP poses that put it there."""
    T_base_tcp, dets, T_cam_board = [], [], []
    for _ in range(n):
        D = rng.uniform(0.6, 1.0)
        uv = rng.uniform([100, 80], [540, 400])
        R = _rot(rng, rot_sigma)
        Tcb = rigid(R, D * np.linalg.solve(K, [*uv, 1.0]) - R @ SPEC.centre)
        obj = SPEC.corner_points()
        img = project(obj, Tcb, K) + rng.normal(0.0, pixel_noise, (len(obj), 2))
        T_base_tcp.append(X @ Tcb @ inv(Y))
        dets.append(BoardDetection(ids=np.arange(len(obj)), image_points=img, object_points=obj))
        T_cam_board.append(Tcb)
    return T_base_tcp, dets, T_cam_board


def test_charuco_noise_free_recovers_the_pose_exactly():
    rng, X, Y = _scene()
    Tb, dets, Tc = _views(rng, X, Y, 15)
    r = solve_charuco(Tb, dets, K)
    dt, dr = pose_difference(r.camera_to_base, X)
    assert dt < 1e-6 and dr < 1e-6
    assert max(pose_difference(r.board_in_tcp, Y)) < 1e-6
    assert r.reprojection_rms < 1e-6 and r.held_out_rms < 1e-6
    # every OpenCV method is exact on exact data (the inverted-pose eye-to-hand convention is right for all)
    for flag in HAND_EYE_METHODS.values():
        assert max(pose_difference(_hand_eye(Tb, Tc, flag), X)) < 1e-6


def test_charuco_with_half_pixel_noise_within_targets():
    errs = []
    for seed in range(3):
        rng, X, Y = _scene(seed)
        Tb, dets, _ = _views(rng, X, Y, 20, pixel_noise=0.5)
        r = solve_charuco(Tb, dets, K)
        errs.append(pose_difference(r.camera_to_base, X))
        assert r.reprojection_rms == pytest.approx(0.5 * np.sqrt(2), rel=0.15)  # the noise, nothing else
        assert r.held_out_rms < 1.2 * 0.5 * np.sqrt(2) * 1.3
        assert r.method in HAND_EYE_METHODS and set(r.candidates) == set(HAND_EYE_METHODS)
    dt, dr = np.max(errs, axis=0)
    assert dt < 0.003 and np.rad2deg(dr) < 0.3  # the acceptance targets with noise: 3 mm, 0.3 deg


def _depth_data(rng, X, Y, n, pixel_noise=0.0, depth_noise=0.0, scale=1.0):
    """Board centres: in the camera from (noisy) pixel + (noisy, scaled) depth, in the base from the TCP pose."""
    Tb, _, Tc = _views(rng, X, Y, n)
    c_tcp = (Y @ np.append(SPEC.centre, 1.0))[:3]  # the centre's known offset on the gripper
    base = np.array([T[:3, :3] @ c_tcp + T[:3, 3] for T in Tb])
    cam_true = np.array([(T @ np.append(SPEC.centre, 1.0))[:3] for T in Tc])
    pix = cam_true[:, :2] / cam_true[:, 2:] @ K[:2, :2].T + K[:2, 2] + rng.normal(0, pixel_noise, (n, 2))
    z = cam_true[:, 2] + rng.normal(0.0, 1.0, n) * depth_noise * cam_true[:, 2] ** 2
    rays = np.column_stack([pix, np.ones(n)]) @ np.linalg.inv(K).T
    return rays * (z / scale)[:, None], base, pix


@pytest.mark.parametrize("scale", [1.0, 1.03])
def test_depth_method_noise_free_is_exact_and_finds_the_depth_scale(scale):
    rng, X, Y = _scene(1)
    cam, base, pix = _depth_data(rng, X, Y, 15, scale=scale)
    r = solve_depth(cam, base, K, pix)
    assert max(pose_difference(r.camera_to_base, X)) < 1e-6
    assert r.depth_scale == pytest.approx(scale, abs=1e-7)
    assert r.fit_rms < 1e-7 and r.held_out_rms < 1e-6 and r.reprojection_rms < 1e-4


def test_depth_method_with_d415_noise():
    errs = []
    for seed in range(3):
        rng, X, Y = _scene(seed)
        cam, base, pix = _depth_data(rng, X, Y, 20, pixel_noise=0.5, depth_noise=D415_DEPTH_NOISE)
        r = solve_depth(cam, base, K, pix)
        errs.append(pose_difference(r.camera_to_base, X))
        assert abs(r.depth_scale - 1.0) < 0.01
    dt, dr = np.max(errs, axis=0)
    # one depth pixel per view, as the authors read it (the procedure fits a plane to ~100): the same targets
    assert dt < 0.003 and np.rad2deg(dr) < 0.3


def test_too_few_views():
    rng, X, Y = _scene()
    Tb, dets, _ = _views(rng, X, Y, 2)
    with pytest.raises(CalibrationError, match="at least 3 views"):
        solve_charuco(Tb, dets, K)
    cam, base, pix = _depth_data(rng, X, Y, 2)
    with pytest.raises(CalibrationError, match="at least 3 views"):
        solve_depth(cam, base, K, pix)


def test_parallel_rotation_axes_are_refused():
    _, X, Y = _scene()
    Tb, dets = [], []
    for k in range(8):  # the gripper only turns about one base-frame axis (its z), and translates
        Rz = cv2.Rodrigues(np.array([0.0, 0.0, 0.3 * k]))[0]
        Tb.append(rigid(Rz @ np.diag([1.0, -1, -1]), [0.1 * np.cos(k), -0.6 + 0.05 * k, 0.2]))
        Tcb = inv(X) @ Tb[-1] @ Y
        obj = SPEC.corner_points()
        dets.append(BoardDetection(ids=np.arange(len(obj)), image_points=project(obj, Tcb, K), object_points=obj))
    with pytest.raises(DegenerateMotion, match="parallel axes"):
        solve_charuco(Tb, dets, K)
    with pytest.raises(DegenerateMotion, match="hardly changes"):
        solve_charuco([Tb[0]] * 5, [dets[0]] * 5, K)


def test_collinear_board_centres_are_refused():
    _, X, _ = _scene()
    base = np.array([[0.0, -0.6, 0.1 * k] for k in range(6)])
    cam = (inv(X)[:3, :3] @ base.T).T + inv(X)[:3, 3]
    with pytest.raises(DegenerateMotion, match="one line"):
        solve_depth(cam, base, K, np.zeros((6, 2)))


def test_mismatched_inputs():
    rng, X, Y = _scene()
    Tb, dets, _ = _views(rng, X, Y, 5)
    with pytest.raises(CalibrationError, match="5 robot poses but 4 detections"):
        solve_charuco(Tb, dets[:4], K)
