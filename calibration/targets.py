"""The calibration target: a ChArUco board — its spec, its image (print and simulator), its mount, detection.

Board frame (OpenCV's ChArUco object frame): origin at the board's top-left outer chessboard corner as
printed, x to the right along the ``squares_x`` columns, y down along the ``squares_y`` rows, z into the
board (away from a viewer who reads it); metres. Chessboard corner ``i`` (a ChArUco id) lies at
``((i % (squares_x - 1)) + 1, (i // (squares_x - 1)) + 1) * square_length``.

The default board (6 x 4 squares of 40 mm, 30 mm DICT_4X4_50 markers, 240 x 160 mm plus a 10 mm white
margin) is read reliably by a 640 x 480 D415-like camera 0.6-1.1 m away. With even square counts its
centre is a chessboard corner, the point the paper's depth method measures.

Detection uses OpenCV >= 4.7's ``cv2.aruco.CharucoDetector.detectBoard`` and
``CharucoBoard.matchImagePoints`` + ``cv2.solvePnP`` (the pre-4.7 functions are gone in OpenCV 5).
"""

from __future__ import annotations

import functools
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calibration.errors import BoardNotFound

MIN_CORNERS = 6  # fewer ChArUco corners than this is "not seen" (PnP on a plane wants well over 4)


@dataclass(frozen=True)
class CharucoBoardSpec:
    """A ChArUco board. Lengths in metres; ``dictionary`` names a ``cv2.aruco`` predefined dictionary."""

    squares_x: int = 6
    squares_y: int = 4
    square_length: float = 0.040
    marker_length: float = 0.030
    dictionary: str = "DICT_4X4_50"
    margin: float = 0.010  # white border around the squares, on the plate and on the print

    def __post_init__(self) -> None:
        if self.squares_x < 3 or self.squares_y < 3:
            raise ValueError(f"CharucoBoardSpec: need at least 3 x 3 squares, got {self.squares_x} x {self.squares_y}")
        for k in ("square_length", "marker_length"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"CharucoBoardSpec.{k} must be finite and > 0 m, got {v!r}")
        if not self.marker_length < self.square_length:
            raise ValueError(f"CharucoBoardSpec: marker_length {self.marker_length} m must be < square_length "
                             f"{self.square_length} m")
        if not (np.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"CharucoBoardSpec.margin must be finite and >= 0 m, got {self.margin!r}")
        if not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"CharucoBoardSpec: unknown ArUco dictionary {self.dictionary!r}")
        need = (self.squares_x * self.squares_y) // 2
        have = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary)).bytesList.shape[0]
        if need > have:
            raise ValueError(f"CharucoBoardSpec: {need} markers needed but {self.dictionary} has {have}")

    @property
    def size(self) -> tuple[float, float]:
        """Width (x) and height (y) of the squared area (m)."""
        return self.squares_x * self.square_length, self.squares_y * self.square_length

    @property
    def plate_size(self) -> tuple[float, float]:
        """Width and height including the margin (m): the printed sheet's useful area, the plate's face."""
        w, h = self.size
        return w + 2 * self.margin, h + 2 * self.margin

    @property
    def centre(self) -> np.ndarray:
        """The board's centre in the board frame (m); a chessboard corner when both square counts are even."""
        w, h = self.size
        return np.array([w / 2, h / 2, 0.0])

    @property
    def n_corners(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    def board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board object (cached per spec)."""
        return _cv_board(self)

    def corner_points(self, ids=None) -> np.ndarray:
        """Board-frame positions (n, 3) of the chessboard corners ``ids`` (all by default), metres."""
        ids = np.arange(self.n_corners) if ids is None else np.asarray(ids, dtype=int).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= self.n_corners):
            raise ValueError(f"corner ids must be in [0, {self.n_corners}), got {ids.tolist()}")
        n = self.squares_x - 1
        return np.column_stack([(ids % n + 1) * self.square_length, (ids // n + 1) * self.square_length,
                                np.zeros(len(ids))])

    def label(self) -> str:
        return (f"ChArUco {self.squares_x}x{self.squares_y}, square {self.square_length * 1000:.1f} mm, "
                f"marker {self.marker_length * 1000:.1f} mm, {self.dictionary}")


@functools.lru_cache(maxsize=8)
def _cv_board(spec: CharucoBoardSpec) -> cv2.aruco.CharucoBoard:
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
    return cv2.aruco.CharucoBoard((spec.squares_x, spec.squares_y), spec.square_length, spec.marker_length, d)


# ----------------------------------------------------------------------------------------------------
# Rendering
# ----------------------------------------------------------------------------------------------------


def render_board(spec: CharucoBoardSpec, pixels_per_square: int = 80) -> np.ndarray:
    """The board with its margin as a uint8 grey image, ``pixels_per_square`` px per square.

    Pixel (column u, row v), edges at integers, shows board point ((u - m) / s, (v - m) / s) * square_length
    for margin m and square s in pixels: image right = board x, image down = board y.
    """
    if pixels_per_square < 8:
        raise ValueError(f"pixels_per_square must be >= 8, got {pixels_per_square}")
    s = int(pixels_per_square)
    m = int(round(spec.margin / spec.square_length * s))
    size = (spec.squares_x * s + 2 * m, spec.squares_y * s + 2 * m)
    return spec.board().generateImage(size, marginSize=m, borderBits=1)


def _png_with_dpi(img: np.ndarray, pixels_per_metre: float) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    data = buf.tobytes()
    ppm = int(round(pixels_per_metre))
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    end_ihdr = 8 + 8 + 13 + 4  # signature, IHDR length+type, IHDR data, CRC
    return data[:end_ihdr] + chunk + data[end_ihdr:]


def _pdf(img: np.ndarray, width_m: float, height_m: float, caption: str) -> bytes:
    """A one-page PDF with ``img`` (grey) placed at exactly width_m x height_m (1 pt = 1/72 inch)."""
    pt = 72.0 / 0.0254
    w_pt, h_pt = width_m * pt, height_m * pt
    a4 = (595.276, 841.89)
    page = a4 if (w_pt + 56 <= a4[0] and h_pt + 100 <= a4[1]) else (w_pt + 56, h_pt + 100)
    if page is not a4 and w_pt + 56 <= a4[1] and h_pt + 100 <= a4[0]:
        page = (a4[1], a4[0])
    x0, y0 = (page[0] - w_pt) / 2, (page[1] - h_pt) / 2
    raw = zlib.compress(np.ascontiguousarray(img, dtype=np.uint8).tobytes())
    safe = caption.replace("\\", "\\\\").replace("(", "\\(").replace(")", "\\)")
    content = (f"q {w_pt:.4f} 0 0 {h_pt:.4f} {x0:.4f} {y0:.4f} cm /Im0 Do Q\n"
               f"BT /F1 9 Tf {x0:.2f} {max(y0 - 20, 10):.2f} Td ({safe}) Tj ET\n").encode()
    objs = [
        b"<< /Type /Catalog /Pages 2 0 R >>",
        b"<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
        (f"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {page[0]:.3f} {page[1]:.3f}] "
         f"/Resources << /XObject << /Im0 4 0 R >> /Font << /F1 6 0 R >> >> /Contents 5 0 R >>").encode(),
        (f"<< /Type /XObject /Subtype /Image /Width {img.shape[1]} /Height {img.shape[0]} /ColorSpace /DeviceGray "
         f"/BitsPerComponent 8 /Interpolate false /Filter /FlateDecode /Length {len(raw)} >>\nstream\n").encode()
        + raw + b"\nendstream",
        f"<< /Length {len(content)} >>\nstream\n".encode() + content + b"endstream",
        b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica >>",
    ]
    out = bytearray(b"%PDF-1.4\n")
    offsets = []
    for i, body in enumerate(objs, start=1):
        offsets.append(len(out))
        out += f"{i} 0 obj\n".encode() + body + b"\nendobj\n"
    xref = len(out)
    out += f"xref\n0 {len(objs) + 1}\n0000000000 65535 f \n".encode()
    for off in offsets:
        out += f"{off:010d} 00000 n \n".encode()
    out += f"trailer\n<< /Size {len(objs) + 1} /Root 1 0 R >>\nstartxref\n{xref}\n%%EOF\n".encode()
    return bytes(out)


def write_board(spec: CharucoBoardSpec, path: str | Path, dpi: float = 300.0) -> Path:
    """Write the board for printing at true scale: ``.png`` (with its DPI recorded) or ``.pdf`` (exact size).

    Print at 100 % ("actual size") and check one square with a ruler: it must measure ``square_length``.
    """
    path = Path(path)
    if path.suffix.lower() not in (".png", ".pdf"):
        raise ValueError(f"board file must end in .png or .pdf, got {path.name!r}")
    if not (np.isfinite(dpi) and dpi >= 50):
        raise ValueError(f"dpi must be >= 50, got {dpi!r}")
    pps = max(8, int(round(spec.square_length / 0.0254 * dpi)))
    img = render_board(spec, pps)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix.lower()
    if suffix == ".png":
        path.write_bytes(_png_with_dpi(img, pps / spec.square_length))
    else:
        w, h = (img.shape[1] / pps) * spec.square_length, (img.shape[0] / pps) * spec.square_length
        path.write_bytes(_pdf(img, w, h, f"{spec.label()}. Print at 100 % scale; a square must measure "
                                         f"{spec.square_length * 1000:.1f} mm."))
    return path


# ----------------------------------------------------------------------------------------------------
# The board on the gripper
# ----------------------------------------------------------------------------------------------------


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class BoardMount:
    """Where the board sits on the gripper, as designed (a bracket holding a flat plate beyond the fingertips).

    The board's face is perpendicular to tool z and faces away from the flange, ``standoff`` m beyond the
    TCP; its centre is at (shift_x, shift_y, standoff) in the TCP frame; at ``yaw`` = 0 the board's x axis
    is tool x (its y axis is -tool y and its z axis -tool z, into the plate). Metres, radians.

    The ChArUco hand-eye solver does not use this (it estimates the board's pose on the gripper); the
    paper's depth method uses the centre (the authors also use a measured offset from the tool), and pose
    selection uses all of it as a nominal guess.
    """

    standoff: float = 0.020
    shift: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0

    def __post_init__(self) -> None:
        vals = [self.standoff, *self.shift, self.yaw]
        if len(self.shift) != 2 or not np.all(np.isfinite(vals)):
            raise ValueError(f"BoardMount: standoff, shift (2 values) and yaw must be finite, got {self}")

    def centre_in_tcp(self) -> np.ndarray:
        """The board centre in the TCP frame (m)."""
        return np.array([self.shift[0], self.shift[1], self.standoff])

    def board_rotation_in_tcp(self) -> np.ndarray:
        return _rot_z(self.yaw) @ np.diag([1.0, -1.0, -1.0])

    def board_in_tcp(self, spec: CharucoBoardSpec) -> np.ndarray:
        """4x4 transform board frame -> TCP frame."""
        R = self.board_rotation_in_tcp()
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = self.centre_in_tcp() - R @ spec.centre
        return T

    def plate_in_tcp(self, thickness: float) -> tuple[np.ndarray, np.ndarray]:
        """(centre (m), rotation 3x3) of a plate of ``thickness`` in the TCP frame, for a simulator: plate frame
        at the plate's middle, z = the face normal (= tool z), x = board x, y = -board y (image up)."""
        c = self.centre_in_tcp() - np.array([0.0, 0.0, thickness / 2])
        return c, _rot_z(self.yaw)


# ----------------------------------------------------------------------------------------------------
# Detection
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class BoardDetection:
    """ChArUco corners found in one image.

    Attributes:
        ids: (n,) chessboard corner ids.
        image_points: (n, 2) pixel coordinates (OpenCV: pixel centres at integers).
        object_points: (n, 3) the same corners in the board frame (m).
        n_markers: ArUco markers detected.
    """

    ids: np.ndarray
    image_points: np.ndarray
    object_points: np.ndarray
    n_markers: int = 0
    marker_corners: tuple = field(default=(), repr=False)

    def __post_init__(self) -> None:
        n = len(self.ids)
        if self.image_points.shape != (n, 2) or self.object_points.shape != (n, 3):
            raise ValueError(f"BoardDetection: shapes ids {self.ids.shape}, image {self.image_points.shape}, "
                             f"object {self.object_points.shape} disagree")

    def __len__(self) -> int:
        return len(self.ids)


def _gray(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if image.ndim == 2:
        return image
    raise ValueError(f"image must be H x W (grey) or H x W x 3 (RGB), got shape {image.shape}")


@functools.lru_cache(maxsize=8)
def _detector(spec: CharucoBoardSpec) -> cv2.aruco.CharucoDetector:
    cp = cv2.aruco.CharucoParameters()
    cp.minMarkers = 1
    cp.tryRefineMarkers = True
    dp = cv2.aruco.DetectorParameters()
    dp.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.CharucoDetector(spec.board(), cp, dp)


def detect_board(image: np.ndarray, spec: CharucoBoardSpec, min_corners: int = MIN_CORNERS) -> BoardDetection:
    """Find the board's ChArUco corners in an RGB (or grey) image.

    Raises:
        BoardNotFound: no markers, fewer than ``min_corners`` corners, or all corners on one line.
    """
    gray = _gray(image)
    corners, ids, marker_corners, marker_ids = _detector(spec).detectBoard(gray)
    n_markers = 0 if marker_ids is None else len(marker_ids)
    n = 0 if ids is None else len(ids)
    if n < min_corners:
        raise BoardNotFound(f"board not found: {n} ChArUco corners ({n_markers} markers) detected, need at least "
                            f"{min_corners}; is the {spec.label()} board in view, lit and sharp?")
    ids = ids.reshape(-1).astype(int)
    if spec.board().checkCharucoCornersCollinear(ids.reshape(-1, 1).astype(np.int32)):
        raise BoardNotFound(f"board corners detected ({n}) all lie on one line: its pose is undetermined")
    pts = corners.reshape(-1, 2).astype(float)
    return BoardDetection(ids=ids, image_points=pts, object_points=spec.corner_points(ids), n_markers=n_markers,
                          marker_corners=tuple(marker_corners))


def project(points: np.ndarray, T_cam_obj: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pinhole projection (no distortion) of (n, 3) points given in an object frame; (n, 2) pixels."""
    P = np.asarray(points, dtype=float) @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    uv = P[:, :2] / P[:, 2:3]
    return uv @ np.asarray(K)[:2, :2].T + np.asarray(K)[:2, 2]


def board_pose(det: BoardDetection, K: np.ndarray) -> tuple[np.ndarray, float]:
    """The board's pose in the camera (4x4 board -> camera, m) by PnP (IPPE, then Levenberg-Marquardt),
    and the RMS reprojection error (px)."""
    K = np.asarray(K, dtype=float)
    obj, img = det.object_points.astype(np.float64), det.image_points.astype(np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise BoardNotFound("solvePnP failed on the detected board corners")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, None, rvec, tvec)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.reshape(3)
    rms = float(np.sqrt(np.mean(np.sum((project(obj, T, K) - img) ** 2, axis=1))))
    return T, rms
