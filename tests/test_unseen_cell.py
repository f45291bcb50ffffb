"""configs/sim_unseen_boxes.toml: the training cell with its 12 boxes at unseen locations (geometry, no simulator)."""

import numpy as np
import pytest
import tomllib

from drivers.pybullet.camera import camera_pose
from drivers.pybullet.spec import CameraSpec
from planning.ballistics import plan_release
from planning.release import optimal_release
from tossingbot.cell.config import CONFIG_DIR, DEFAULT_CELL, Boxes, box_opening_corners, load_cell

UNSEEN = CONFIG_DIR / "sim_unseen_boxes.toml"
UR5_REACH = 0.875  # m: the training cell's nearest opening point, beyond the UR5's 0.85 m reach


@pytest.fixture(scope="module")
def unseen():
    return load_cell(UNSEEN)


def footprints(boxes: Boxes) -> list[np.ndarray]:
    """Each box's outer footprint (opening grown by the walls), 4 x 2 corners in xy."""
    b = boxes
    outer = Boxes((b.size[0] + 2 * b.wall, b.size[1] + 2 * b.wall, b.size[2]), b.wall, b.targets, b.yaw)
    return [box_opening_corners(outer, k) for k in range(len(b.targets))]


def separation(a: np.ndarray, b: np.ndarray) -> float:
    """Largest gap (m) between two convex polygons along a separating axis of their edges; <= 0: they overlap."""
    best = -np.inf
    for poly in (a, b):
        for i in range(len(poly)):
            e = poly[(i + 1) % len(poly)] - poly[i]
            n = np.array([-e[1], e[0]]) / np.linalg.norm(e)
            pa, pb = a @ n, b @ n
            best = max(best, pb.min() - pa.max(), pa.min() - pb.max())
    return float(best)


def distance_from_axis(rect: np.ndarray) -> float:
    """Distance (m) from the base axis (the xy origin) to the nearest point of a rectangle not containing it."""
    d = []
    for i in range(4):
        p, q = rect[i], rect[(i + 1) % 4]
        t = np.clip(-p @ (q - p) / ((q - p) @ (q - p)), 0.0, 1.0)
        d.append(np.linalg.norm(p + t * (q - p)))
    return float(min(d))


def without_changed_keys(data: dict) -> dict:
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    data.pop("name")
    for key in ("targets", "yaw"):
        data["boxes"].pop(key)
    cams = {k: dict(v) for k, v in data.pop("cameras").items()}
    for key in ("position", "look_at", "up"):
        cams["overhead"].pop(key)
    return {**data, "cameras": cams}


def test_only_the_boxes_and_the_overhead_camera_pose_differ_from_the_training_cell(unseen, cell):
    train, new = (tomllib.loads(p.read_text()) for p in (DEFAULT_CELL, UNSEEN))
    assert without_changed_keys(new) == without_changed_keys(train)
    assert unseen.boxes.targets.shape == cell.boxes.targets.shape == (12, 3)
    assert unseen.boxes.size == cell.boxes.size and unseen.boxes.wall == cell.boxes.wall
    assert np.all(unseen.boxes.targets[:, 2] == cell.boxes.targets[:, 2])  # box tops at the same height


def test_new_boxes_overlap_neither_the_training_boxes_nor_each_other(unseen, cell):
    new, train = footprints(unseen.boxes), footprints(cell.boxes)
    assert min(separation(a, b) for a in new for b in train) > 0.03  # 4.0 cm designed
    assert min(separation(new[i], new[j]) for i in range(12) for j in range(i + 1, 12)) > 0.01  # 1.05 cm designed


def test_openings_are_beyond_the_reach_and_clear_of_the_workspace(unseen):
    ws = unseen.workspace
    ws_rect = np.array([[ws.x[0], ws.y[0]], [ws.x[1], ws.y[0]], [ws.x[1], ws.y[1]], [ws.x[0], ws.y[1]]])
    for k, rect in enumerate(footprints(unseen.boxes)):
        assert distance_from_axis(box_opening_corners(unseen.boxes, k)) > UR5_REACH
        assert separation(rect, ws_rect) > 0.10


def test_boxes_stand_on_the_simulated_table_with_10_cm_to_spare(unseen):
    import pybullet as p

    from drivers.pybullet.scene import build_scene
    from tossingbot.cell.sim_spec import sim_spec

    client = p.connect(p.DIRECT)
    try:
        lo, hi = p.getAABB(build_scene(client, sim_spec(unseen))["table"][0], physicsClientId=client)
    finally:
        p.disconnect(client)
    corners = np.vstack(footprints(unseen.boxes))
    assert np.all(corners >= np.array(lo[:2]) + 0.10) and np.all(corners <= np.array(hi[:2]) - 0.10)


def test_long_side_is_radial(unseen):
    t = unseen.boxes.targets
    diff = np.angle(np.exp(1j * (unseen.boxes.yaw - np.arctan2(t[:, 1], t[:, 0]))))
    assert np.allclose(diff, 0.0, atol=1e-4)


def test_every_new_box_needs_a_feasible_release_with_10_percent_speed_margin(arm, unseen):
    rel = unseen.release
    cfg = optimal_release(arm, rel.c_d, rel.c_h, unseen.limits, rel.velocity_margin)
    speeds = [plan_release(p, rel.c_d, rel.c_h, rel.gravity).speed for p in unseen.boxes.targets]
    assert cfg.max_speed / max(speeds) - 1 >= 0.10


def test_the_overhead_camera_looks_straight_down_and_sees_every_opening(unseen):
    cam = unseen.cameras["overhead"]
    view = cam.look_at - cam.position
    assert np.allclose(view[:2], 0.0) and view[2] < 0
    T = camera_pose(CameraSpec("overhead", tuple(cam.position), tuple(cam.look_at), tuple(cam.up)))
    b = unseen.boxes
    for k in range(len(b.targets)):
        corners = np.column_stack([box_opening_corners(b, k), np.full(4, b.targets[k, 2])])
        pc = (corners - T[:3, 3]) @ T[:3, :3]  # base -> camera (OpenCV) frame
        assert np.all(pc[:, 2] > cam.near) and np.all(pc[:, 2] < cam.far)
        u, v = cam.fx * pc[:, 0] / pc[:, 2] + cam.cx, cam.fy * pc[:, 1] / pc[:, 2] + cam.cy
        assert np.all((u >= 10) & (u <= cam.width - 1 - 10)), (k, u)
        assert np.all((v >= 10) & (v <= cam.height - 1 - 10)), (k, v)
    assert cam.position[2] - unseen.table_height < cam.far  # the table (box floors) is inside the depth range
