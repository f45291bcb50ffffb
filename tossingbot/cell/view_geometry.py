"""The geometry ``tossingbot.cell.validation`` checks a cell with: cameras' poses and projections, box and bin
outlines and the gaps between them, the boxes' walls as slabs that block camera rays, and the sample points of
the box openings and the picking workspace.

Frames and units: the robot base frame (z up), metres; camera frames are OpenCV's (x right, y down, z forward);
pixels are OpenCV's (pixel centres at integer coordinates, u along the image width, v down).
"""

from __future__ import annotations

import math

import numpy as np

from tossingbot.cell.config import Boxes, Camera, Cell, box_opening_corners

FLOOR_SAMPLE_HEIGHT = 0.01  # m above the table: the height of the floor samples (a small object's top)
RIM_SAMPLE_SPACING = 0.02  # m between rim samples
FLOOR_GRID = (7, 11)  # floor samples across x along (width, length) of an opening
SIDE_GRID = (29, 37)  # workspace floor samples (along y, along x): 2.5 cm apart in the shipped cell
SAMPLE_INSET = 0.003  # m: samples lie this far inside the opening (off the walls' inner faces)


def camera_to_base(cam: Camera, name: str = "camera") -> np.ndarray:
    """The 4x4 camera-to-base pose (OpenCV camera frame) of a cell file's camera (position, look-at, up);
    ``name`` is what its errors call it."""
    from drivers.pybullet.camera import camera_pose
    from drivers.pybullet.spec import CameraSpec

    return camera_pose(CameraSpec(name, tuple(map(float, cam.position)), tuple(map(float, cam.look_at)),
                                  tuple(map(float, cam.up))))


def project(cam: Camera, pose: np.ndarray, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, v, depth) of base-frame points (n x 3, m) in ``cam``: pixels and metres along the optical axis."""
    pc = (np.asarray(points, dtype=float) - pose[:3, 3]) @ pose[:3, :3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = cam.fx * pc[:, 0] / z + cam.cx, cam.fy * pc[:, 1] / z + cam.cy
    return u, v, z


def pixel_margin(cam: Camera, u: np.ndarray, v: np.ndarray, depth: np.ndarray) -> float:
    """The smallest distance (px) of projected points to the image border (the outermost pixel centres); negative
    outside the image; -inf when a point is behind the camera."""
    if np.any(depth <= 0):
        return -math.inf
    return float(np.min([u, cam.width - 1 - u, v, cam.height - 1 - v]))


def outer_boxes(boxes: Boxes) -> Boxes:
    """The boxes' outer footprints: the openings grown by the wall on every side."""
    b = boxes
    return Boxes((b.size[0] + 2 * b.wall, b.size[1] + 2 * b.wall, b.size[2]), b.wall, b.targets, b.yaw)


def polygon_gap(a: np.ndarray, b: np.ndarray) -> float:
    """The distance (m) between two convex polygons (k x 2 corners, in order); negative when they overlap (then
    minus the smallest overlap along an edge normal)."""
    best = -math.inf
    for poly in (a, b):
        for i in range(len(poly)):
            e = poly[(i + 1) % len(poly)] - poly[i]
            n = np.array([-e[1], e[0]]) / np.linalg.norm(e)
            pa, pb = a @ n, b @ n
            best = max(best, pb.min() - pa.max(), pa.min() - pb.max())
    if best <= 0:
        return float(best)
    return min(_point_polygon_distance(p, q) for p, q in ((a, b), (b, a)))


def _point_polygon_distance(points: np.ndarray, poly: np.ndarray) -> float:
    """The smallest distance (m) from ``points`` (n x 2) to the edges of ``poly``."""
    best = math.inf
    for i in range(len(poly)):
        p, q = poly[i], poly[(i + 1) % len(poly)]
        e = q - p
        t = np.clip((points - p) @ e / (e @ e), 0.0, 1.0)
        best = min(best, float(np.min(np.linalg.norm(points - (p + t[:, None] * e), axis=1))))
    return best


def distance_to_boxes(boxes: Boxes, xy: np.ndarray) -> np.ndarray:
    """Per point (n x 2, m) and box: the horizontal distance (n x boxes, m) to the box's outer footprint; 0
    inside it."""
    d = np.asarray(xy, dtype=float)[:, None, :2] - boxes.targets[None, :, :2]
    c, s = np.cos(boxes.yaw), np.sin(boxes.yaw)
    u, v = c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]
    hl, hw = boxes.size[0] / 2 + boxes.wall, boxes.size[1] / 2 + boxes.wall
    return np.hypot(np.maximum(np.abs(u) - hl, 0.0), np.maximum(np.abs(v) - hw, 0.0))


def wall_slabs(cell: Cell, k: int) -> list[tuple[np.ndarray, float, np.ndarray, np.ndarray]]:
    """Box ``k``'s four walls as (centre xy (2,), yaw, local lower corner (3,), local upper corner (3,)) boxes:
    local x along the box's yaw, z from the table to the box top (as ``drivers.pybullet.scene`` builds them)."""
    b = cell.boxes
    hl, hw, t = b.size[0] / 2, b.size[1] / 2, b.wall
    z0, z1 = cell.table_height, cell.table_height + b.size[2]
    local = [((-hl - t, hw, z0), (hl + t, hw + t, z1)), ((-hl - t, -hw - t, z0), (hl + t, -hw, z1)),
             ((hl, -hw, z0), (hl + t, hw, z1)), ((-hl - t, -hw, z0), (-hl, hw, z1))]
    return [(b.targets[k, :2], float(b.yaw[k]), np.array(lo, float), np.array(hi, float)) for lo, hi in local]


def rays_blocked(origin: np.ndarray, points: np.ndarray, slabs, end_slack: float = 1e-6) -> np.ndarray:
    """Per point (n x 3, m): does the segment from ``origin`` (3,) to it pass through any of ``slabs``
    (``wall_slabs``' tuples)? Hits within ``end_slack`` (fraction of the segment) of the point do not count."""
    hit = np.zeros(len(points), dtype=bool)
    for centre, yaw, lo, hi in slabs:
        c, s = math.cos(yaw), math.sin(yaw)
        R = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # base -> box-local rotation
        off = np.array([centre[0], centre[1], 0.0])
        o = R @ (np.asarray(origin, float) - off)
        d = (np.asarray(points, float) - off) @ R.T - o
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - o) / d, (hi - o) / d
        inside_axis = (d == 0) & (o >= lo) & (o <= hi)  # parallel to a slab and inside it: no bound on that axis
        t_lo = np.where(d == 0, np.where(inside_axis, -np.inf, np.inf), np.minimum(t1, t2))
        t_hi = np.where(d == 0, np.where(inside_axis, np.inf, -np.inf), np.maximum(t1, t2))
        enter, leave = t_lo.max(axis=1), t_hi.min(axis=1)
        hit |= (enter < leave) & (leave > 0) & (enter < 1 - end_slack)
    return hit


def bin_wall_slabs(cell: Cell) -> list[tuple[np.ndarray, float, np.ndarray, np.ndarray]]:
    """The bin's four low walls (``workspace.wall_height`` above its floor, ``BIN_WALL_THICKNESS`` thick, outside
    the workspace bounds, as ``drivers.pybullet.scene`` builds them) as ``wall_slabs``' tuples; none without
    walls."""
    from drivers.pybullet.scene import BIN_WALL_THICKNESS

    ws = cell.workspace
    if ws.wall_height <= 0:
        return []
    (x0, x1), (y0, y1), t = ws.x, ws.y, BIN_WALL_THICKNESS
    hl, hw, z0, z1 = (x1 - x0) / 2, (y1 - y0) / 2, ws.z_bottom, ws.z_bottom + ws.wall_height
    local = [((-hl - t, hw, z0), (hl + t, hw + t, z1)), ((-hl - t, -hw - t, z0), (hl + t, -hw, z1)),
             ((hl, -hw, z0), (hl + t, hw, z1)), ((-hl - t, -hw, z0), (-hl, hw, z1))]
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    return [(centre, 0.0, np.array(lo, float), np.array(hi, float)) for lo, hi in local]


def cell_footprint_px(cam: Camera, pose: np.ndarray, points: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Per point (n x 3, m): how many pixels of ``cam``'s image (at ``pose``) a step of ``step`` m along the
    base frame's x and along its y spans there: (along x, along y), px."""
    points = np.asarray(points, dtype=float)
    u, v, _ = project(cam, pose, points)
    ux, vx, _ = project(cam, pose, points + np.array([step, 0.0, 0.0]))
    uy, vy, _ = project(cam, pose, points + np.array([0.0, step, 0.0]))
    return np.hypot(ux - u, vx - v), np.hypot(uy - u, vy - v)


def opening_samples(cell: Cell, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Box ``k``'s sample points (m, base frame): its rim at the top (``RIM_SAMPLE_SPACING`` apart, corners
    included) and a ``FLOOR_GRID`` over its floor at ``FLOOR_SAMPLE_HEIGHT``, ``SAMPLE_INSET`` inside the walls."""
    b = cell.boxes
    inner = Boxes((b.size[0] - 2 * SAMPLE_INSET, b.size[1] - 2 * SAMPLE_INSET, b.size[2]), b.wall, b.targets, b.yaw)
    corners = box_opening_corners(inner, k)
    rim = []
    for i in range(4):
        p, q = corners[i], corners[(i + 1) % 4]
        n = max(2, int(math.ceil(np.linalg.norm(q - p) / RIM_SAMPLE_SPACING)))
        rim.append(p + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * (q - p))
    top = float(b.targets[k, 2])
    rim = np.column_stack([np.vstack(rim), np.full(sum(len(r) for r in rim), top)])
    nw, nl = FLOOR_GRID
    s, t = np.meshgrid(np.linspace(-0.5, 0.5, nl) * inner.size[0], np.linspace(-0.5, 0.5, nw) * inner.size[1])
    c, sn = math.cos(b.yaw[k]), math.sin(b.yaw[k])
    x = b.targets[k, 0] + c * s.ravel() - sn * t.ravel()
    y = b.targets[k, 1] + sn * s.ravel() + c * t.ravel()
    floor = np.column_stack([x, y, np.full(x.size, cell.table_height + FLOOR_SAMPLE_HEIGHT)])
    return rim, floor


def workspace_samples(cell: Cell) -> np.ndarray:
    """A ``SIDE_GRID`` over the workspace's floor (m, base frame), 5 mm above it."""
    ws = cell.workspace
    ny, nx = SIDE_GRID
    gx, gy = np.meshgrid(np.linspace(*ws.x, nx), np.linspace(*ws.y, ny))
    return np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, ws.z_bottom + 0.005)])


def table_rectangle() -> np.ndarray:
    """The simulated table top's 4 corners (4 x 2, m; ``drivers.pybullet.scene``)."""
    from drivers.pybullet.scene import TABLE_CENTER_XY, TABLE_SIZE

    (cx, cy), (hx, hy) = TABLE_CENTER_XY, (TABLE_SIZE[0] / 2, TABLE_SIZE[1] / 2)
    return np.array([[cx - hx, cy - hy], [cx + hx, cy - hy], [cx + hx, cy + hy], [cx - hx, cy + hy]])


def bin_rectangle(cell: Cell) -> np.ndarray:
    """The bin's outer footprint (4 x 2, m): the workspace bounds grown by the simulator's bin wall (if any)."""
    from drivers.pybullet.scene import BIN_WALL_THICKNESS

    ws = cell.workspace
    t = BIN_WALL_THICKNESS if ws.wall_height > 0 else 0.0
    (x0, x1), (y0, y1) = ws.x, ws.y
    return np.array([[x0 - t, y0 - t], [x1 + t, y0 - t], [x1 + t, y1 + t], [x0 - t, y1 + t]])
