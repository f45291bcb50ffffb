"""RGB-D heightmaps of the picking workspace (Sec. III-A) and their normalisation.

A heightmap is a top-down orthographic image of the workspace: each cell is a ``resolution`` x
``resolution`` vertical column of space, holding the height (m) of the highest observed surface in it
above the workspace bottom ``z_bottom`` and that surface's colour. For the default cell it is 140 rows
x 180 columns at 5 mm over the 0.9 x 0.7 m workspace.

Convention (the app relies on it; keep it exactly), robot base frame, metres:

- row ``i`` <-> ``y = y0 + (i + 0.5) * resolution`` (rows run along +y),
- column ``j`` <-> ``x = x0 + (j + 0.5) * resolution`` (columns run along +x),
- a cell's point is ``z = z_bottom + height``.

Empty cells. Two kinds of cell receive no depth point: (a) sampling gaps, where the camera's pixel
footprint on a slanted surface is wider than a cell (the far side of the bin seen from the side camera)
and (b) occlusion shadows (behind objects and behind the bin's near wall). Gaps are filled from the
nearest measured cell within ``fill_radius`` cells (default 1.5: the 8 neighbours), which recovers the
surface there without inventing geometry. Cells farther than that from any measurement are left at
height 0 (the bin floor, the only surface known to lie under every column) with colour 0 and
``valid = False``. This is the convention of the paper's authors' code (VPG), and it is deliberately
conservative: filling shadows from their neighbours would extend every object backwards over the floor
behind it and create phantom graspable surface, whereas "floor, unobserved" only costs a failed grasp the
network learns from; consumers that must not act on unobserved cells use the ``valid`` mask.

Normalisation (Sec. III-A): colour on the 0-1 scale and height (m) are mean-subtracted and divided by the
standard deviation of a pre-recorded set of 100 heightmaps (``HeightmapStats``; recorded in the simulator by
``tossingbot.bench.heightmap_stats``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy import ndimage

DEFAULT_MAX_HEIGHT = 0.30  # m above z_bottom: taller points (nothing in the bin is) are clipped to it
DEFAULT_FILL_RADIUS = 1.5  # cells: sampling gaps up to this far from a measured cell are filled


# ----------------------------------------------------------------------------------------------------
# Geometry of the grid
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HeightmapSpec:
    """The heightmap grid: workspace bounds (m, base frame), bottom z (m), cell size (m), height clip (m).

    ``x`` and ``y`` are (min, max) bounds; their extents must be whole multiples of ``resolution``
    (to 1e-6 cells) so that the grid tiles the workspace exactly.
    """

    x: tuple[float, float]
    y: tuple[float, float]
    z_bottom: float
    resolution: float = 0.005
    max_height: float = DEFAULT_MAX_HEIGHT

    def __post_init__(self) -> None:
        vals = [*self.x, *self.y, self.z_bottom, self.resolution, self.max_height]
        if len(self.x) != 2 or len(self.y) != 2 or not all(math.isfinite(float(v)) for v in vals):
            raise ValueError(f"HeightmapSpec: bounds x = {self.x}, y = {self.y}, z_bottom = {self.z_bottom}, "
                             f"resolution = {self.resolution}, max_height = {self.max_height} must be finite pairs "
                             f"and numbers")
        if self.resolution <= 0 or self.max_height <= 0:
            raise ValueError(f"HeightmapSpec: resolution ({self.resolution} m) and max_height ({self.max_height} m) "
                             f"must be > 0")
        for name, (lo, hi) in (("x", self.x), ("y", self.y)):
            if not lo < hi:
                raise ValueError(f"HeightmapSpec: {name} bounds {(lo, hi)} must be increasing")
            cells = (hi - lo) / self.resolution
            if abs(cells - round(cells)) > 1e-6:
                raise ValueError(f"HeightmapSpec: the {name} extent {hi - lo:.6g} m is not a whole number of "
                                 f"{self.resolution} m cells ({cells:.6g})")

    @property
    def shape(self) -> tuple[int, int]:
        """(rows along y, columns along x) in cells: (140, 180) for the default cell."""
        return (round((self.y[1] - self.y[0]) / self.resolution), round((self.x[1] - self.x[0]) / self.resolution))

    @classmethod
    def from_workspace(cls, workspace, max_height: float = DEFAULT_MAX_HEIGHT) -> HeightmapSpec:
        """The grid of a ``tossingbot.cell.config.Workspace`` (anything with ``x``, ``y``, ``z_bottom``,
        ``resolution``)."""
        return cls(x=(float(workspace.x[0]), float(workspace.x[1])), y=(float(workspace.y[0]), float(workspace.y[1])),
                   z_bottom=float(workspace.z_bottom), resolution=float(workspace.resolution), max_height=max_height)


def pixel_to_point(spec: HeightmapSpec, i, j, height=0.0) -> np.ndarray:
    """Base-frame point (m) of cell (row ``i``, column ``j``) at ``height`` (m above ``z_bottom``).

    Scalars give shape (3,); arrays broadcast and give shape (..., 3). Indices may be fractional
    (sub-cell positions); ``i``, ``j`` = 0 is the centre of the first cell.
    """
    i, j, h = np.broadcast_arrays(np.asarray(i, dtype=float), np.asarray(j, dtype=float),
                                  np.asarray(height, dtype=float))
    x = spec.x[0] + (j + 0.5) * spec.resolution
    y = spec.y[0] + (i + 0.5) * spec.resolution
    return np.stack([x, y, spec.z_bottom + h], axis=-1)


def point_to_pixel(spec: HeightmapSpec, x, y, clip: bool = False):
    """Cell (row ``i``, column ``j``) containing base-frame (``x``, ``y``) (m).

    Scalars give a tuple of ints; arrays give a tuple of int arrays. A point outside the workspace
    raises ``ValueError`` naming it and the bounds, unless ``clip`` (then the nearest edge cell).
    """
    xa, ya = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    rows, cols = spec.shape
    j = np.floor((xa - spec.x[0]) / spec.resolution).astype(np.int64)
    i = np.floor((ya - spec.y[0]) / spec.resolution).astype(np.int64)
    if clip:
        i, j = np.clip(i, 0, rows - 1), np.clip(j, 0, cols - 1)
    else:
        bad = ~np.isfinite(xa) | ~np.isfinite(ya) | (i < 0) | (i >= rows) | (j < 0) | (j >= cols)
        if np.any(bad):
            k = np.flatnonzero(bad.ravel())[0]
            raise ValueError(f"point (x, y) = ({xa.ravel()[k]:.4f}, {ya.ravel()[k]:.4f}) m is outside the heightmap "
                             f"bounds x {spec.x}, y {spec.y} m")
    if i.ndim == 0:
        return int(i), int(j)
    return i, j


# ----------------------------------------------------------------------------------------------------
# RGB-D -> heightmap
# ----------------------------------------------------------------------------------------------------


class Heightmap(NamedTuple):
    """A heightmap (unpacks as ``color, height, valid``).

    Attributes:
        color: rows x cols x 3 uint8 RGB of the highest point in each cell (0 where unobserved).
        height: rows x cols float32 height above ``z_bottom`` (m), in [0, max_height] (0 where unobserved).
        valid: rows x cols bool: the cell was measured or gap-filled (see the module docstring).
    """

    color: np.ndarray
    height: np.ndarray
    valid: np.ndarray


def _intrinsics_matrix(K) -> np.ndarray:
    if hasattr(K, "matrix"):
        K = K.matrix
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"intrinsics must be a CameraIntrinsics or a finite 3x3 matrix with fx, fy > 0, got {K!r}")
    return K


def _pose_matrix(T) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"cam_to_base must be a finite 4x4 transform, got shape {T.shape}")
    R = T[:3, :3]
    ortho = float(np.abs(R @ R.T - np.eye(3)).max())
    if ortho > 1e-4 or np.linalg.det(R) < 0:
        raise ValueError(f"cam_to_base rotation is not a rotation (|R R^T - I| = {ortho:.2g}, "
                         f"det = {np.linalg.det(R):.3f})")
    return T


def backproject(depth: np.ndarray, K, cam_to_base) -> tuple[np.ndarray, np.ndarray]:
    """Base-frame points (H x W x 3, m) of a depth image (m along the optical axis, OpenCV camera frame),
    and the mask of valid (finite, > 0) depth pixels. Invalid pixels' points are meaningless."""
    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"depth must be H x W, got shape {depth.shape}")
    Km, T = _intrinsics_matrix(K), _pose_matrix(cam_to_base)
    h, w = depth.shape
    xn = ((np.arange(w) - Km[0, 2]) / Km[0, 0]).astype(np.float32)[None, :]
    yn = ((np.arange(h) - Km[1, 2]) / Km[1, 1]).astype(np.float32)[:, None]
    R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
    valid = np.isfinite(depth) & (depth > 0)
    z = np.where(valid, depth, 0.0).astype(np.float32)
    pts = np.empty((h, w, 3), dtype=np.float32)
    for a in range(3):  # base = R @ (z * [xn, yn, 1]) + t, one coordinate at a time (no H x W x 3 x 3 temporaries)
        pts[..., a] = z * (R[a, 0] * xn + R[a, 1] * yn + R[a, 2]) + t[a]
    return pts, valid


def heightmap_from_rgbd(color: np.ndarray, depth: np.ndarray, K, cam_to_base, spec: HeightmapSpec,
                        fill_radius: float = DEFAULT_FILL_RADIUS) -> Heightmap:
    """Orthographic heightmap of one aligned RGB-D capture.

    Args:
        color: H x W x 3 uint8 RGB, aligned to ``depth``.
        depth: H x W depth along the optical axis (m); 0 (or non-finite) = invalid.
        K: ``drivers.interface.CameraIntrinsics`` or the 3x3 camera matrix (pixels).
        cam_to_base: 4x4 camera-to-base transform (OpenCV camera frame: x right, y down, z forward).
        spec: the grid.
        fill_radius: sampling gaps within this many cells of a measured cell take that cell's value
            (0 disables filling).

    Valid depth pixels are back-projected to the base frame; points whose (x, y) lie inside the bounds
    are binned into cells; each cell keeps its highest point and that point's colour. Heights are
    ``z - z_bottom`` clipped to [0, max_height]. Vectorised: about 10 ms for 640 x 480.
    """
    color = np.asarray(color)
    depth = np.asarray(depth)
    if color.shape != (*depth.shape, 3):
        raise ValueError(f"color must be H x W x 3 matching depth {depth.shape}, got {color.shape}")
    if color.dtype != np.uint8:
        raise ValueError(f"color must be uint8 (0-255), got {color.dtype}")
    if not fill_radius >= 0:
        raise ValueError(f"fill_radius must be >= 0 cells, got {fill_radius}")
    Km, T = _intrinsics_matrix(K), _pose_matrix(cam_to_base)
    rows, cols = spec.shape
    w_img = depth.shape[1]
    depth = depth.astype(np.float32, copy=False).ravel()
    pix = np.flatnonzero((depth > 0) & (depth < np.inf))  # 0, NaN and inf are invalid
    z = depth[pix]
    xn = ((pix % w_img - Km[0, 2]) / Km[0, 0]).astype(np.float32)
    yn = ((pix // w_img - Km[1, 2]) / Km[1, 1]).astype(np.float32)
    R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
    inv = np.float32(1.0 / spec.resolution)
    # cell coordinates of base = R @ (z * [xn, yn, 1]) + t; only the pixels that land inside the bounds are kept
    fj = (z * (R[0, 0] * xn + R[0, 1] * yn + R[0, 2]) + (t[0] - np.float32(spec.x[0]))) * inv
    fi = (z * (R[1, 0] * xn + R[1, 1] * yn + R[1, 2]) + (t[1] - np.float32(spec.y[0]))) * inv
    inside = np.flatnonzero((fj >= 0) & (fj < cols) & (fi >= 0) & (fi < rows))
    flat = fi[inside].astype(np.int64) * cols + fj[inside].astype(np.int64)  # truncation = floor for >= 0
    pz = z[inside] * (R[2, 0] * xn[inside] + R[2, 1] * yn[inside] + R[2, 2]) + t[2]
    h = np.clip(pz - np.float32(spec.z_bottom), 0.0, np.float32(spec.max_height)).astype(np.float32)
    pix = pix[inside]

    best = np.full(rows * cols, -np.inf, dtype=np.float32)
    np.maximum.at(best, flat, h)
    measured = np.isfinite(best)
    height = np.where(measured, best, 0.0).astype(np.float32)
    col_out = np.zeros((rows * cols, 3), dtype=np.uint8)
    top = np.flatnonzero(h == best[flat])  # the highest point(s) of each cell
    col_out[flat[top]] = color.reshape(-1, 3)[pix[top]]

    height = height.reshape(rows, cols)
    col_out = col_out.reshape(rows, cols, 3)
    measured = measured.reshape(rows, cols)
    valid_out = measured.copy()
    if fill_radius > 0 and measured.any() and not measured.all():
        dist, (ni, nj) = ndimage.distance_transform_edt(~measured, return_indices=True)
        gap = (~measured) & (dist <= fill_radius)
        height[gap] = height[ni[gap], nj[gap]]
        col_out[gap] = col_out[ni[gap], nj[gap]]
        valid_out |= gap
    return Heightmap(col_out, height, valid_out)


# ----------------------------------------------------------------------------------------------------
# Normalisation
# ----------------------------------------------------------------------------------------------------

STATS_FORMAT = "tossingbot.heightmap_stats"  # the file format's id (unchanged when the module moved)
STATS_VERSION = 1


class HeightmapStatsError(ValueError):
    """A heightmap statistics file is missing, unreadable, or has a bad field."""


@dataclass(frozen=True)
class HeightmapStats:
    """Per-channel mean and standard deviation of heightmaps: colour on the 0-1 scale (R, G, B), height in m.

    ``n_images`` and ``source`` record where they came from (informational).
    """

    color_mean: tuple[float, float, float]
    color_std: tuple[float, float, float]
    height_mean: float
    height_std: float
    n_images: int = 0
    source: str = ""

    def __post_init__(self) -> None:
        _check_stats_fields(self.to_dict(), "HeightmapStats")

    def to_dict(self) -> dict:
        return {"format": STATS_FORMAT, "version": STATS_VERSION,
                "color_mean": [float(v) for v in self.color_mean], "color_std": [float(v) for v in self.color_std],
                "height_mean": float(self.height_mean), "height_std": float(self.height_std),
                "n_images": int(self.n_images), "source": str(self.source)}

    def save(self, path: str | Path) -> Path:
        """Write as JSON (atomically: a temporary file renamed over ``path``)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> HeightmapStats:
        """Read and validate a file written by ``save``; raises ``HeightmapStatsError`` naming the file and field."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise HeightmapStatsError(f"heightmap stats file {path} does not exist") from None
        except (OSError, UnicodeDecodeError) as e:
            raise HeightmapStatsError(f"heightmap stats file {path} cannot be read: {e}") from None
        except json.JSONDecodeError as e:
            raise HeightmapStatsError(f"heightmap stats file {path} is not valid JSON: {e}") from None
        if not isinstance(data, dict):
            raise HeightmapStatsError(f"heightmap stats file {path}: expected a JSON object, got {type(data).__name__}")
        if data.get("format") != STATS_FORMAT:
            raise HeightmapStatsError(f"heightmap stats file {path}: 'format' = {data.get('format')!r}, expected "
                                      f"{STATS_FORMAT!r}")
        if data.get("version") != STATS_VERSION:
            raise HeightmapStatsError(f"heightmap stats file {path}: 'version' = {data.get('version')!r}, expected "
                                      f"{STATS_VERSION}")
        _check_stats_fields(data, f"heightmap stats file {path}")
        return cls(tuple(float(v) for v in data["color_mean"]), tuple(float(v) for v in data["color_std"]),
                   float(data["height_mean"]), float(data["height_std"]), int(data.get("n_images", 0)),
                   str(data.get("source", "")))


def _check_stats_fields(d: dict, where: str) -> None:
    def number(v) -> bool:
        return isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool) and math.isfinite(v)

    for key in ("color_mean", "color_std"):
        v = d.get(key)
        if not isinstance(v, (list, tuple)) or len(v) != 3 or not all(number(x) for x in v):
            raise HeightmapStatsError(f"{where}: '{key}' = {v!r} must be 3 finite numbers (R, G, B on the 0-1 scale)")
    for key in ("height_mean", "height_std"):
        if not number(d.get(key)):
            raise HeightmapStatsError(f"{where}: '{key}' = {d.get(key)!r} must be a finite number (m)")
    if any(s <= 0 for s in d["color_std"]) or d["height_std"] <= 0:
        raise HeightmapStatsError(f"{where}: 'color_std' = {list(d['color_std'])} and 'height_std' = "
                                  f"{d['height_std']} must be > 0")
    n = d.get("n_images", 0)
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 0:
        raise HeightmapStatsError(f"{where}: 'n_images' = {n!r} must be an integer >= 0")


def record_heightmap_stats(heightmaps: Iterable, source: str = "") -> HeightmapStats:
    """Mean and standard deviation over every cell of ``heightmaps`` (each a ``Heightmap`` or a
    (color, height[, valid]) tuple), accumulated in float64.

    All cells count, unobserved ones included: the statistics are those of what the network is fed.
    """
    n = 0
    cells = 0
    s_c, ss_c = np.zeros(3), np.zeros(3)
    s_h = ss_h = 0.0
    for hm in heightmaps:
        color, height = np.asarray(hm[0]), np.asarray(hm[1])
        if color.ndim != 3 or color.shape[2] != 3 or height.shape != color.shape[:2]:
            raise ValueError(f"heightmap {n}: color {color.shape} must be rows x cols x 3 and height {height.shape} "
                             f"rows x cols")
        c = color.reshape(-1, 3).astype(np.float64) / 255.0
        h = height.reshape(-1).astype(np.float64)
        s_c += c.sum(0)
        ss_c += (c * c).sum(0)
        s_h += h.sum()
        ss_h += (h * h).sum()
        cells += h.size
        n += 1
    if n == 0:
        raise ValueError("record_heightmap_stats: no heightmaps given")
    mc, mh = s_c / cells, s_h / cells
    sc = np.sqrt(np.maximum(ss_c / cells - mc * mc, 0.0))
    sh = math.sqrt(max(ss_h / cells - mh * mh, 0.0))
    eps = 1e-6  # a constant channel (a synthetic test set) must still give a usable divisor
    return HeightmapStats(tuple(float(v) for v in mc), tuple(float(max(v, eps)) for v in sc), float(mh),
                          float(max(sh, eps)), n_images=n, source=source)


def normalise(color_hm: np.ndarray, height_hm: np.ndarray, stats: HeightmapStats) -> np.ndarray:
    """Network input: float32 (4, rows, cols) = ((RGB / 255 - mean) / std, (height - mean) / std)."""
    color_hm, height_hm = np.asarray(color_hm), np.asarray(height_hm)
    if color_hm.ndim != 3 or color_hm.shape[2] != 3 or height_hm.shape != color_hm.shape[:2]:
        raise ValueError(f"color {color_hm.shape} must be rows x cols x 3 and height {height_hm.shape} rows x cols")
    out = np.empty((4, *height_hm.shape), dtype=np.float32)
    for c in range(3):
        out[c] = (color_hm[..., c].astype(np.float32) / 255.0 - stats.color_mean[c]) / stats.color_std[c]
    out[3] = (height_hm.astype(np.float32) - stats.height_mean) / stats.height_std
    return out
