"""Is a cell file usable? ``check_cell(cell)`` checks, before anything moves, what ``load_cell`` cannot see in
one key at a time: that the arm can throw into every box with speed to spare, that the boxes stand apart, clear
of the bin, the throw and the table's edge, and that the cameras see what the loop needs (every box opening
from the overhead camera, the picking workspace from the side camera).

Frames and units: the robot base frame (z up), metres, seconds; camera frames are OpenCV's (x right, y down,
z forward) with the pose of ``drivers.pybullet.camera.camera_pose`` (position, look-at, up); pixels are
OpenCV's (pixel centres at integer coordinates, u along the image width, v down).

The rules and their limits (the module constants below, the sample grids' in ``tossingbot.cell.view_geometry``;
``thresholds()`` repeats the limits):

- **Top.** Every box stands on the table: its target z (the middle of its top opening) is
  ``table_height + boxes.size[2]`` within ``TOP_TOLERANCE``.
- **Reach with a speed margin.** The release speed the physics controller commands for a box's target
  (``planning.ballistics.plan_release``) leaves at least ``MIN_SPEED_MARGIN`` of the largest release speed the
  release configuration reaches (``planning.release.optimal_release``): ``max_speed / speed - 1``. The
  residual and the exploration (up to the largest speed) need room above physics. The throw to the box must
  plan (``planning.throw.plan_throw`` from the post-grasp state).
- **Clear of the throw.** The TCP's path of a throw to every box, at the box's physics speed and at the largest
  feasible speed (the two ends of what exploration commands), keeps ``MIN_THROW_CLEARANCE`` horizontally from
  every box's walls wherever it is lower than ``THROW_PASS_HEIGHT`` above the box tops.
- **Apart.** The outer faces of two boxes' walls are at least ``MIN_BOX_GAP`` apart; a box's walls are
  ``MIN_WORKSPACE_GAP`` from the bin's walls (the picking workspace grown by the simulator's bin wall); in the
  simulator, ``MIN_TABLE_EDGE_GAP`` inside the table's edge (``drivers.pybullet.scene``: 3 x 3 m).
- **Overhead camera.** Every box's opening (its rim sampled every ~2 cm at the top, and a grid over its floor
  ``FLOOR_SAMPLE_HEIGHT`` above the table: what lands there) projects inside the image at least
  ``MIN_PIXEL_MARGIN`` px from its border, between the clip planes, with the floor no deeper than
  ``max_tracking_depth()`` along the optical axis (beyond it D415 depth noise swamps the tracker's
  depth-change threshold). No sample its own walls leave visible is hidden by another box's walls (a ray
  from the camera to it passes through none; with every top at one height, as the Top rule makes them, that
  can only happen to a camera below the tops), and at least ``MIN_FLOOR_VISIBLE`` of the floor is seen past
  the box's own walls (the rest is the hidden strip the tracker's frames during the fall cover; the shipped
  cells' worst box sees 47 %).
- **Side camera.** A grid over the workspace's floor (``SIDE_GRID``), where the arm reaches it top-down
  (``planning.grasp.top_down_reach`` at the bin floor: the part of the heightmap a grasp can use), projects
  inside the side image with ``MIN_PIXEL_MARGIN``, between the clip planes, and no box's walls hide any of it.
  (The shipped cell's side camera misses the bin's two near floor corners by 2 px: beyond the reach.) At least
  ``MIN_SIDE_FLOOR_VISIBLE`` of those samples are seen past the bin's own low walls (the shipped cell: 91 %), and a
  heightmap cell there spans at least ``MIN_SIDE_PX_PER_CELL`` px of the image along x and along y (the shipped
  cell: 0.96 px at the least; a camera that grazes the bin leaves cells no depth pixel falls in).
- **Cameras above what they see.** The overhead camera above the table, the side camera above the bin's floor
  (a camera under the table would render its underside). A camera's look-at away from its position and its up
  off the viewing direction are ``load_cell``'s to check.
- **The bin.** Clear of the robot's base (``ROBOT_BASE_RADIUS`` about the base axis: the simulator's riser); in
  the simulator, its floor (``workspace.z_bottom``) is the table top, within ``TOP_TOLERANCE``.

Any number of boxes from 1 up. A real cell (``simulated=False``) has no simulated table, and its cameras
come from devices and calibration files: the camera rules apply to the ``[cameras.*]`` sections it has.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from tossingbot.cell.config import Camera, Cell, ConfigError, box_opening_corners
from tossingbot.cell.view_geometry import (
    FLOOR_SAMPLE_HEIGHT,
    bin_rectangle,
    bin_wall_slabs,
    camera_to_base,
    cell_footprint_px,
    distance_to_boxes,
    opening_samples,
    outer_boxes,
    pixel_margin,
    polygon_gap,
    project,
    rays_blocked,
    table_rectangle,
    wall_slabs,
    workspace_samples,
)

TOP_TOLERANCE = 1e-3  # m
MIN_SPEED_MARGIN = 0.10  # of the release speed: max_speed / speed - 1
MIN_THROW_CLEARANCE = 0.05  # m, horizontal, from the TCP's throw path to any box's walls
THROW_PASS_HEIGHT = 0.10  # m above the box tops: higher TCP samples pass over the boxes
MIN_BOX_GAP = 0.005  # m between two boxes' outer wall faces
MIN_WORKSPACE_GAP = 0.02  # m between a box's walls and the bin's walls
MIN_TABLE_EDGE_GAP = 0.05  # m from a box's walls to the simulated table's edge
MIN_PIXEL_MARGIN = 10.0  # px from every checked point's projection to the image border (outermost pixel centres)
MIN_FLOOR_VISIBLE = 0.4  # fraction of a box's floor samples its own walls leave visible to the overhead camera
MIN_SIDE_FLOOR_VISIBLE = 0.75  # fraction of the graspable floor samples the bin's walls leave the side camera
MIN_SIDE_PX_PER_CELL = 0.5  # px: the side image's extent of one heightmap cell, along x and along y, at least
ROBOT_BASE_RADIUS = 0.085  # m: the robot's base (the simulator's riser) about the base axis, outside the bin
DEPTH_SIGMAS = 4.0  # the tracker's depth-change threshold in sigmas of its filtered depth difference, at least


class CellError(ConfigError):
    """A cell file that loads but cannot work: a box out of reach or in the way, or out of a camera's view."""


def max_tracking_depth() -> float:
    """The deepest point (m along the optical axis) where the landing tracker's depth-change threshold is
    ``DEPTH_SIGMAS`` standard deviations of its 5 x 5 median-filtered difference of two D415-like frames.

    The simulator's D415 noise (``tossingbot.cell.sim_spec.D415_DEPTH_NOISE``, sigma_1 at 1 m) grows as z^2;
    a two-frame difference has sqrt(2) times that, and a median over n = 25 pixels about 1.2533 / sqrt(n) of it
    (the median's efficiency), so sigma(z) = 0.3133 sqrt(2) sigma_1 z^2 / 1 m^2 (1.7 mm at 1.8 m, as
    ``tossingbot.perception.landing`` says) and z_max = sqrt(threshold / (DEPTH_SIGMAS x that at 1 m)):
    1.94 m for the 8 mm threshold.
    """
    from tossingbot.cell.sim_spec import D415_DEPTH_NOISE
    from tossingbot.perception.landing import LandingThresholds

    th = LandingThresholds()
    sigma_at_1m = 1.2533 / th.smooth * math.sqrt(2.0) * D415_DEPTH_NOISE
    return math.sqrt(th.depth_change / (DEPTH_SIGMAS * sigma_at_1m))


# ----------------------------------------------------------------------------------------------------
# The report
# ----------------------------------------------------------------------------------------------------

@dataclass
class CellReport:
    """What ``validate_cell`` found: per box and per camera the figures the rules look at, and the errors.

    Attributes:
        cell: the cell file.
        n_boxes: how many boxes.
        max_release_speed: the largest release speed of the release configuration (m/s).
        boxes: per box: ``target`` (m), ``distance`` from the base axis (m), ``throw_distance`` d from the
            release point (m), ``release_speed`` |v| and ``v_hat_xy`` (m/s), ``speed_margin``,
            ``throw_clearance`` (m, of throws to this box), ``nearest_box`` and ``gap_to_nearest_box`` (m),
            ``gap_to_bin`` and ``gap_to_table_edge`` (m), and under ``overhead``: ``u``/``v`` ranges and
            ``footprint_px`` (area of the projected opening, px^2), ``pixel_margin`` (px), ``floor_depth`` (m),
            ``floor_visible`` (fraction), ``hidden_by`` (boxes whose walls hide part of it).
        side: the side camera's view of the workspace: ``workspace_in_view`` (fraction of the floor grid inside
            the image), ``grasp_reach`` (m), and of the graspable part: ``u``/``v`` ranges, ``pixel_margin``
            (px), ``depth`` range (m), ``hidden_by`` (boxes).
        errors: one line per broken rule, naming the box or camera, the value and the limit.
        notes: what was not checked, and why.
        thresholds: the rules' limits.
    """

    cell: str
    n_boxes: int
    max_release_speed: float | None = None
    boxes: list[dict] = field(default_factory=list)
    side: dict | None = None
    errors: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    thresholds: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.errors

    def to_dict(self) -> dict:
        return {"ok": self.ok, **asdict(self)}


def thresholds() -> dict:
    """The rules' limits, by name (units in the names)."""
    return {"top_tolerance_m": TOP_TOLERANCE, "min_speed_margin": MIN_SPEED_MARGIN,
            "min_throw_clearance_m": MIN_THROW_CLEARANCE, "throw_pass_height_m": THROW_PASS_HEIGHT,
            "min_box_gap_m": MIN_BOX_GAP, "min_workspace_gap_m": MIN_WORKSPACE_GAP,
            "min_table_edge_gap_m": MIN_TABLE_EDGE_GAP, "min_pixel_margin_px": MIN_PIXEL_MARGIN,
            "min_floor_visible": MIN_FLOOR_VISIBLE, "min_side_floor_visible": MIN_SIDE_FLOOR_VISIBLE,
            "min_side_px_per_cell": MIN_SIDE_PX_PER_CELL, "robot_base_radius_m": ROBOT_BASE_RADIUS,
            "max_tracking_depth_m": max_tracking_depth()}


def _fmt(p) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in np.asarray(p, dtype=float)) + ")"


def validate_cell(cell: Cell, simulated: bool = True, arm=None) -> CellReport:
    """Check ``cell`` against every rule of the module docstring; nothing moves, nothing is simulated.

    ``simulated``: the cell runs in the simulator (its table exists; the cell file's ``side`` and ``overhead``
    cameras are what the simulator renders, so both must be there). ``arm``: the cell's arm model
    (``tossingbot.cell.arm.cell_arm``; built when None). Returns the report; ``check_cell`` raises on errors.
    """
    rep = CellReport(cell=str(cell.path), n_boxes=len(cell.boxes.targets), thresholds=thresholds())
    b, n = cell.boxes, len(cell.boxes.targets)
    rows = [{"index": k, "target": b.targets[k].tolist(), "yaw": float(b.yaw[k]),
             "distance": float(np.hypot(*b.targets[k, :2]))} for k in range(n)]
    rep.boxes = rows

    top = cell.table_height + b.size[2]
    for k in range(n):
        if abs(b.targets[k, 2] - top) > TOP_TOLERANCE:
            rep.errors.append(f"box {k}: target z = {b.targets[k, 2]:.4f} m is not its top: a box standing on the "
                              f"table (table_height {cell.table_height} m + height {b.size[2]} m) has its top at "
                              f"z = {top:.4f} m (tolerance {TOP_TOLERANCE * 1e3:.0f} mm)")
    if simulated and abs(cell.workspace.z_bottom - cell.table_height) > TOP_TOLERANCE:
        rep.errors.append(f"workspace: z_bottom = {cell.workspace.z_bottom} m is not the table's height "
                          f"{cell.table_height} m: the simulated bin's floor is the table top, so grasps would close "
                          f"{cell.workspace.z_bottom - cell.table_height:+.3f} m from it (tolerance "
                          f"{TOP_TOLERANCE * 1e3:.0f} mm)")
    from tossingbot.cell.arm import cell_arm

    arm = arm or cell_arm(cell)
    _check_reach(cell, rep, arm)
    _check_layout(cell, rep, simulated)
    for name in ("overhead", "side"):
        if name not in cell.cameras:
            if simulated:
                rep.errors.append(f"camera {name}: the cell file has no [cameras.{name}] (the simulator renders "
                                  f"the side camera for the heightmaps and the overhead camera for landings)")
            else:
                rep.notes.append(f"camera {name}: not in the cell file (a real cell's camera: its view is not "
                                 f"checked here)")
    if "overhead" in cell.cameras:
        _check_overhead(cell, rep)
    if "side" in cell.cameras:
        _check_side(cell, rep, arm)
    return rep


def calibrated_side_camera(cell: Cell, calibration) -> Camera:
    """The side camera as a calibration file (a ``CameraCalibration``) has it: its pose and intrinsics, with the
    cell file's clip planes (a D415's 0.1-3 m where the cell file has no side camera)."""
    T, K = np.asarray(calibration.camera_to_base, dtype=float), calibration.intrinsics
    side = cell.cameras.get("side")
    near, far = (side.near, side.far) if side is not None else (0.1, 3.0)
    # position, look-at and up give back the pose itself: up is the image's -y (OpenCV's y points down)
    return Camera(position=T[:3, 3].copy(), look_at=T[:3, 3] + T[:3, 2], up=-T[:3, 1], width=K.width,
                  height=K.height, fx=K.fx, fy=K.fy, cx=K.cx, cy=K.cy, near=near, far=far)


def check_calibrated_side(cell: Cell, calibration, path: str = "", arm=None) -> CellReport:
    """The side-camera rules (module docstring) for the camera pose and intrinsics of a calibration file
    (``path``, what the errors name), where a run's heightmaps come from: ``CellError`` if it cannot see the bin
    as they need; the report (its ``side`` figures) else."""
    from tossingbot.cell.arm import cell_arm

    rep = CellReport(cell=str(cell.path), n_boxes=len(cell.boxes.targets), thresholds=thresholds())
    _check_side(replace(cell, cameras={**cell.cameras, "side": calibrated_side_camera(cell, calibration)}), rep,
                arm or cell_arm(cell))
    if rep.errors:
        raise CellError(f"calibration file {path}: the side camera where it puts it cannot be used for the "
                        f"heightmaps of cell {cell.path}:\n  " + "\n  ".join(rep.errors))
    return rep


def check_cell(cell: Cell, simulated: bool = True, arm=None) -> CellReport:
    """``validate_cell``, raising ``CellError`` (a ``ConfigError``: the CLI exits 2) with every error found, one
    per line, each naming the box or camera, the value and the limit."""
    rep = validate_cell(cell, simulated, arm)
    if rep.errors:
        raise CellError(f"cell {cell.path} is not usable ({len(rep.errors)} problem"
                        f"{'s' if len(rep.errors) > 1 else ''}; `tossingbot check-cell {cell.path}` reports "
                        f"every figure):\n  " + "\n  ".join(rep.errors))
    return rep


def _check_reach(cell: Cell, rep: CellReport, arm) -> None:
    from planning.ballistics import plan_release
    from planning.errors import PlanningError
    from planning.kinematics import fk
    from planning.release import optimal_release
    from planning.throw import plan_throw
    from tossingbot.cell.arm import post_grasp_state, throw_input

    rel, b = cell.release, cell.boxes
    try:
        cfg = optimal_release(arm, rel.c_d, rel.c_h, cell.limits, rel.velocity_margin)
    except PlanningError as e:
        rep.errors.append(f"release (c_d {rel.c_d} m, c_h {rel.c_h} m): {e}")
        return
    try:
        q0 = post_grasp_state(cell, arm)
    except PlanningError as e:
        rep.errors.append(f"workspace: the post-grasp state over its centre ({cell.post_grasp_height} m above the "
                          f"bin floor), where throws start, is out of reach: {e}")
        return
    rep.max_release_speed = cfg.max_speed
    inp = throw_input(cell, release_cfg=cfg)
    outer = outer_boxes(b)
    top = float(b.targets[:, 2].max())
    for k, row in enumerate(rep.boxes):
        where = f"box {k} at {_fmt(b.targets[k])} m"
        try:
            r = plan_release(b.targets[k], rel.c_d, rel.c_h, rel.gravity)
        except PlanningError as e:
            rep.errors.append(f"{where}: {e}")
            continue
        margin = cfg.max_speed / r.speed - 1.0
        row.update(throw_distance=float(np.linalg.norm(b.targets[k, :2] - r.position[:2])),
                   release_speed=r.speed, v_hat_xy=r.horizontal_speed, speed_margin=margin)
        if margin < MIN_SPEED_MARGIN:
            rep.errors.append(f"{where}, {row['distance']:.3f} m from the base axis: out of reach with a speed "
                              f"margin: its throw needs {r.speed:.3f} m/s of the {cfg.max_speed:.3f} m/s the "
                              f"release configuration reaches, margin {margin:.1%} < {MIN_SPEED_MARGIN:.0%}")
            continue
        clearance, closest = math.inf, None
        try:
            for speed in (None, cfg.max_speed * (1 - 1e-9)):
                tr = plan_throw(arm, inp, b.targets[k], q0, speed=speed).trajectory
                tcp = np.array([fk(arm, q)[:3, 3] for q in tr.q[::4]])
                low = tcp[tcp[:, 2] < top + THROW_PASS_HEIGHT]
                if len(low):
                    d = distance_to_boxes(outer, low[:, :2])
                    j = int(np.argmin(d.min(axis=0)))
                    if d[:, j].min() < clearance:
                        clearance, closest = float(d[:, j].min()), j
        except PlanningError as e:
            rep.errors.append(f"{where}: the throw cannot be planned: {e}")
            continue
        row["throw_clearance"] = None if closest is None else clearance
        if closest is not None and clearance < MIN_THROW_CLEARANCE:
            rep.errors.append(f"{where}: in the way of the throw: a throw to it passes {clearance * 100:.1f} cm "
                              f"from box {closest}'s walls lower than {THROW_PASS_HEIGHT * 100:.0f} cm above the box "
                              f"tops (minimum {MIN_THROW_CLEARANCE * 100:.0f} cm)")


def _check_layout(cell: Cell, rep: CellReport, simulated: bool) -> None:
    b = cell.boxes
    outer = outer_boxes(b)
    rects = [box_opening_corners(outer, k) for k in range(len(b.targets))]
    bin_rect = bin_rectangle(cell)
    lo_b, hi_b = bin_rect.min(axis=0), bin_rect.max(axis=0)
    to_axis = float(np.hypot(*np.clip(np.zeros(2), lo_b, hi_b)))  # the bin's nearest point to the base axis
    if to_axis < ROBOT_BASE_RADIUS:
        rep.errors.append(f"workspace (x {list(cell.workspace.x)}, y {list(cell.workspace.y)} m): the bin with its "
                          f"walls comes {to_axis:.3f} m from the base axis, over the robot's base (radius "
                          f"{ROBOT_BASE_RADIUS} m)")
    table = table_rectangle() if simulated else None
    for k, (row, rect) in enumerate(zip(rep.boxes, rects, strict=True)):
        where = f"box {k} at {_fmt(b.targets[k])} m"
        gaps = [(polygon_gap(rect, other), j) for j, other in enumerate(rects) if j != k]
        if gaps:
            gap, j = min(gaps)
            row.update(nearest_box=j, gap_to_nearest_box=gap)
            if gap < MIN_BOX_GAP and k < j:
                what = "overlaps" if gap < 0 else "is too close to"
                rep.errors.append(f"{where} {what} box {j} at {_fmt(b.targets[j])} m: the gap between their walls is "
                                  f"{gap * 100:.1f} cm (minimum {MIN_BOX_GAP * 100:.1f} cm)")
        gap = polygon_gap(rect, bin_rect)
        row["gap_to_bin"] = gap
        if gap < MIN_WORKSPACE_GAP:
            rep.errors.append(f"{where} {'overlaps' if gap < 0 else 'is too close to'} the picking workspace's bin "
                              f"(x {list(cell.workspace.x)}, y {list(cell.workspace.y)} m): gap {gap * 100:.1f} cm "
                              f"(minimum {MIN_WORKSPACE_GAP * 100:.0f} cm)")
        if table is not None:
            lo, hi = table.min(axis=0), table.max(axis=0)
            edge = float(np.min(np.concatenate([rect - lo, hi - rect])))
            row["gap_to_table_edge"] = edge
            if edge < MIN_TABLE_EDGE_GAP:
                rep.errors.append(f"{where}: its walls are {edge * 100:.1f} cm inside the simulated table's edge "
                                  f"(x {lo[0]:.2f}..{hi[0]:.2f}, y {lo[1]:.2f}..{hi[1]:.2f} m; minimum "
                                  f"{MIN_TABLE_EDGE_GAP * 100:.0f} cm)")


def _camera_pose(cell: Cell, name: str, rep: CellReport) -> np.ndarray | None:
    """The camera-to-base pose of the cell file's camera ``name``; None, with the error in ``rep``, if it has none."""
    try:
        return camera_to_base(cell.cameras[name], name)
    except ValueError as e:
        rep.errors.append(str(e))
        return None


def _check_overhead(cell: Cell, rep: CellReport) -> None:
    cam = cell.cameras["overhead"]
    pose = _camera_pose(cell, "overhead", rep)
    if pose is None:
        return
    eye = pose[:3, 3]
    if eye[2] <= cell.table_height + FLOOR_SAMPLE_HEIGHT:
        rep.errors.append(f"camera overhead at {_fmt(eye)} m: it must be above the table (z {cell.table_height} m) "
                          f"to see the boxes' floors")
        return
    n = len(cell.boxes.targets)
    slabs = [wall_slabs(cell, k) for k in range(n)]
    depth_max = max_tracking_depth()
    for k, row in enumerate(rep.boxes):
        where = f"box {k} at {_fmt(cell.boxes.targets[k])} m"
        rim, floor = opening_samples(cell, k)
        corners = np.column_stack([box_opening_corners(cell.boxes, k), np.full(4, cell.boxes.targets[k, 2])])
        pts = np.vstack([rim, floor])
        u, v, z = project(cam, pose, pts)
        margin = pixel_margin(cam, u, v, z)
        uc, vc, zc = project(cam, pose, corners)
        area = 0.5 * abs(float(np.dot(uc, np.roll(vc, -1)) - np.dot(vc, np.roll(uc, -1)))) if np.all(zc > 0) else 0.0
        floor_depth = float(z[len(rim):].max())
        ov = {"u": [float(u.min()), float(u.max())], "v": [float(v.min()), float(v.max())], "footprint_px": area,
              "pixel_margin": margin, "floor_depth": floor_depth}
        row["overhead"] = ov
        if not margin >= MIN_PIXEL_MARGIN:  # NaN too
            if math.isinf(margin):
                rep.errors.append(f"{where}: its opening is behind the overhead camera (at {_fmt(eye)} m, looking "
                                  f"at {_fmt(cam.look_at)} m)")
            else:
                rep.errors.append(f"{where}: its opening is {'outside' if margin < 0 else 'too near the edge of'} "
                                  f"the overhead camera's image: it spans u {u.min():.0f}..{u.max():.0f}, v "
                                  f"{v.min():.0f}..{v.max():.0f} px of {cam.width} x {cam.height} (margin "
                                  f"{margin:.0f} px, minimum {MIN_PIXEL_MARGIN:.0f} px; camera at {_fmt(eye)} m, "
                                  f"looking at {_fmt(cam.look_at)} m)")
            continue
        if z.min() <= cam.near or z.max() >= cam.far:
            rep.errors.append(f"{where}: its opening lies {z.min():.3f}..{z.max():.3f} m from the overhead camera, "
                              f"outside its clip planes {cam.near}..{cam.far} m")
        if floor_depth > depth_max:
            rep.errors.append(f"{where}: its floor is {floor_depth:.3f} m deep in the overhead camera's view, beyond "
                              f"the {depth_max:.2f} m at which depth noise swamps the landing tracker's depth-change "
                              f"threshold ({DEPTH_SIGMAS:.0f} sigma)")
        own = rays_blocked(eye, floor, slabs[k])  # the strip along the walls on the camera's side
        seen = np.concatenate([np.ones(len(rim), bool), ~own])
        hidden_by = []
        for j in range(n):
            if j != k:
                blocked = rays_blocked(eye, pts, slabs[j]) & seen
                if blocked.any():
                    hidden_by.append(j)
                    rep.errors.append(f"{where}: box {j}'s walls hide {blocked.sum()} of the {len(pts)} sampled points "
                                      f"of its opening ({blocked[:len(rim)].sum()} on the rim) from the overhead "
                                      f"camera (at {_fmt(eye)} m)")
        ov["floor_visible"] = float(1.0 - own.mean())
        ov["hidden_by"] = hidden_by
        if ov["floor_visible"] < MIN_FLOOR_VISIBLE:
            rep.errors.append(f"{where}: the overhead camera (at {_fmt(eye)} m) sees {ov['floor_visible']:.0%} of its "
                              f"floor past its own walls (minimum {MIN_FLOOR_VISIBLE:.0%}): it looks in too obliquely")


def _check_side(cell: Cell, rep: CellReport, arm) -> None:
    from planning.errors import PlanningError
    from planning.grasp import top_down_reach

    cam = cell.cameras["side"]
    pose = _camera_pose(cell, "side", rep)
    if pose is None:
        return
    eye = pose[:3, 3]
    ws = cell.workspace
    if eye[2] <= ws.z_bottom + 0.005:
        rep.errors.append(f"camera side at {_fmt(eye)} m: it must be above the bin's floor (z {ws.z_bottom} m) to "
                          f"see it")
        return
    floor = workspace_samples(cell)
    try:
        reach = top_down_reach(arm, ws.z_bottom, cell.grasp_seed)
    except PlanningError as e:
        rep.errors.append(f"workspace: no top-down grasp reaches its floor: {e}")
        return
    graspable = floor[np.hypot(floor[:, 0], floor[:, 1]) <= reach]
    u, v, z = project(cam, pose, floor)
    inside = (z > 0) & (u >= 0) & (u <= cam.width - 1) & (v >= 0) & (v <= cam.height - 1)
    rep.side = {"workspace_in_view": float(inside.mean()), "grasp_reach": reach, "graspable_samples": len(graspable),
                "hidden_by": []}
    what = f"the picking workspace (x {list(ws.x)}, y {list(ws.y)} m) within the arm's {reach:.3f} m top-down reach"
    if len(graspable) == 0:
        rep.errors.append(f"workspace (x {list(ws.x)}, y {list(ws.y)} m): no part of its floor lies within the arm's "
                          f"{reach:.3f} m top-down reach")
        return
    u, v, z = project(cam, pose, graspable)
    margin = pixel_margin(cam, u, v, z)
    rep.side.update(u=[float(u.min()), float(u.max())], v=[float(v.min()), float(v.max())], pixel_margin=margin,
                    depth=[float(z.min()), float(z.max())])
    if not margin >= MIN_PIXEL_MARGIN:  # NaN too
        view = "it is behind the camera" if math.isinf(margin) else (
            f"it spans u {u.min():.0f}..{u.max():.0f}, v {v.min():.0f}..{v.max():.0f} px of {cam.width} x "
            f"{cam.height} (margin {margin:.0f} px, minimum {MIN_PIXEL_MARGIN:.0f} px)")
        rep.errors.append(f"camera side (at {_fmt(eye)} m, looking at {_fmt(cam.look_at)} m): {what} is not inside "
                          f"its view: {view}")
        return
    if z.min() <= cam.near or z.max() >= cam.far:
        rep.errors.append(f"camera side: {what} lies {z.min():.3f}..{z.max():.3f} m from it, outside its clip planes "
                          f"{cam.near}..{cam.far} m")
    for k in range(len(cell.boxes.targets)):
        blocked = rays_blocked(eye, graspable, wall_slabs(cell, k))
        if blocked.any():
            rep.side["hidden_by"].append(k)
            rep.errors.append(f"box {k} at {_fmt(cell.boxes.targets[k])} m: its walls hide {blocked.sum()} of the "
                              f"{len(graspable)} sampled points of {what} from the side camera (at {_fmt(eye)} m)")
    hidden = rays_blocked(eye, graspable, bin_wall_slabs(cell))
    visible = float(1.0 - hidden.mean())
    along_x, along_y = cell_footprint_px(cam, pose, graspable, ws.resolution)
    px = [float(along_x.min()), float(along_y.min())]
    rep.side.update(floor_visible=visible, px_per_cell=px)
    if visible < MIN_SIDE_FLOOR_VISIBLE:
        rep.errors.append(f"camera side (at {_fmt(eye)} m): the bin's walls ({ws.wall_height} m high) hide "
                          f"{1 - visible:.0%} of {what}; at least {MIN_SIDE_FLOOR_VISIBLE:.0%} must be seen past "
                          f"them: it looks in too obliquely")
    if min(px) < MIN_SIDE_PX_PER_CELL:
        rep.errors.append(f"camera side (at {_fmt(eye)} m): a heightmap cell ({ws.resolution * 1e3:.1f} mm) of {what} "
                          f"spans as little as {px[0]:.2f} px along x and {px[1]:.2f} px along y of its image "
                          f"(minimum {MIN_SIDE_PX_PER_CELL} px each): the heightmap would have cells no depth pixel "
                          f"falls in")
