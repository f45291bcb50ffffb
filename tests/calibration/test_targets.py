"""The board: its image, print files at true scale, the mount geometry, and detection with OpenCV's ChArUco API."""

import struct
import zlib

import cv2
import numpy as np
import pytest

from calibration.errors import BoardNotFound
from calibration.targets import BoardMount, CharucoBoardSpec, board_pose, detect_board, render_board, write_board

SPEC = CharucoBoardSpec()


def test_rendered_board_is_detected_where_the_spec_puts_its_corners():
    s = 80
    img = render_board(SPEC, s)
    m = round(SPEC.margin / SPEC.square_length * s)
    assert img.shape == (SPEC.squares_y * s + 2 * m, SPEC.squares_x * s + 2 * m)
    det = detect_board(img, SPEC)
    assert sorted(det.ids.tolist()) == list(range(SPEC.n_corners))
    expected = det.object_points[:, :2] / SPEC.square_length * s + m - 0.5  # OpenCV: pixel centres at integers
    np.testing.assert_allclose(det.image_points, expected, atol=0.05)
    assert np.allclose(SPEC.corner_points([7])[0], SPEC.centre)  # 6 x 4 squares: the centre is corner 7


def test_board_pose_from_a_warped_view():
    K = np.array([[616.0, 0, 320], [0, 616, 240], [0, 0, 1]])
    s = 80
    m = round(SPEC.margin / SPEC.square_length * s)
    img = render_board(SPEC, s)
    R = cv2.Rodrigues(np.array([0.3, -0.2, 0.1]))[0]
    t = np.array([-0.12, -0.08, 0.7])
    # homography board-image pixels -> camera pixels for the board plane at pose (R, t)
    A = np.array([[SPEC.square_length / s, 0, -(m - 0.5) * SPEC.square_length / s],
                  [0, SPEC.square_length / s, -(m - 0.5) * SPEC.square_length / s], [0, 0, 1]])
    H = K @ np.column_stack([R[:, 0], R[:, 1], t]) @ A
    view = cv2.warpPerspective(img, H, (640, 480), flags=cv2.INTER_AREA, borderValue=128)
    det = detect_board(view, SPEC)
    T, rms = board_pose(det, K)
    assert len(det) >= 12 and rms < 0.5
    angle = np.linalg.norm(cv2.Rodrigues(T[:3, :3].T @ R)[0])
    assert np.linalg.norm(T[:3, 3] - t) < 3e-3 and np.rad2deg(angle) < 1.0  # one view: PnP's tilt is loose


def test_board_not_found():
    with pytest.raises(BoardNotFound, match="0 ChArUco corners"):
        detect_board(np.full((480, 640, 3), 200, np.uint8), SPEC)
    with pytest.raises(ValueError):
        detect_board(np.zeros((4, 4, 4, 4), np.uint8), SPEC)


def test_print_files_at_true_scale(tmp_path):
    png = write_board(SPEC, tmp_path / "board.png", dpi=300)
    data = png.read_bytes()
    i = data.index(b"pHYs")
    ppm_x, ppm_y, unit = struct.unpack(">IIB", data[i + 4:i + 13])
    img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    w_m, h_m = SPEC.plate_size
    assert unit == 1 and ppm_x == ppm_y  # pixels per metre
    assert abs(img.shape[1] / ppm_x - w_m) < 1e-3 and abs(img.shape[0] / ppm_y - h_m) < 1e-3
    assert zlib.crc32(data[i:i + 13]) & 0xFFFFFFFF == struct.unpack(">I", data[i + 13:i + 17])[0]
    pdf = write_board(SPEC, tmp_path / "board.pdf").read_bytes()
    assert pdf.startswith(b"%PDF-1.4") and pdf.rstrip().endswith(b"%%EOF")
    w_pt = float(pdf.split(b" 0 0 ")[0].split(b"q ")[-1])  # the image's width on the page (points)
    assert w_pt / 72 * 0.0254 == pytest.approx(w_m, abs=1e-4)
    with pytest.raises(ValueError, match=r"\.png or \.pdf"):
        write_board(SPEC, tmp_path / "board.svg")


def test_mount_geometry():
    mount = BoardMount(standoff=0.02, shift=(0.01, -0.02), yaw=0.4)
    B = mount.board_in_tcp(SPEC)
    assert np.allclose(B[:3, :3] @ SPEC.centre + B[:3, 3], [0.01, -0.02, 0.02])
    assert np.allclose(B[:3, 2], [0, 0, -1])  # board z points into the plate, toward the flange
    assert np.isclose(np.linalg.det(B[:3, :3]), 1.0)
    c, R = mount.plate_in_tcp(0.004)
    assert np.allclose(c, [0.01, -0.02, 0.018]) and np.allclose(R[:, 0], B[:3, 0])


def test_spec_validation():
    with pytest.raises(ValueError, match="marker_length"):
        CharucoBoardSpec(marker_length=0.05)
    with pytest.raises(ValueError, match="dictionary"):
        CharucoBoardSpec(dictionary="DICT_NOPE")
    with pytest.raises(ValueError, match="markers needed"):
        CharucoBoardSpec(squares_x=20, squares_y=20)
