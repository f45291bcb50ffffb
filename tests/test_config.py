import numpy as np
import pytest

from planning.ballistics import plan_release
from planning.release import optimal_release
from tossingbot.cell.config import DEFAULT_CELL, Boxes, ConfigError, box_opening_corners, load_cell


def test_sim_cell_matches_the_paper_setup(cell):
    ws = cell.workspace
    assert (ws.x[1] - ws.x[0], ws.y[1] - ws.y[0]) == pytest.approx((0.9, 0.7))
    assert ws.shape == (140, 180) and ws.resolution == 0.005
    assert len(cell.boxes.targets) == 12 and cell.boxes.size == (0.25, 0.15, 0.20)
    assert (cell.release.c_d, cell.release.c_h) == (0.70, 0.04)
    assert set(cell.cameras) == {"side", "overhead"}
    assert cell.dt == 0.002


def test_every_box_opening_is_beyond_the_ur5_reach(cell):
    for k in range(len(cell.boxes.targets)):
        corners = box_opening_corners(cell.boxes, k)
        # nearest point of the opening's rectangle to the base axis: check corners and edges densely
        edges = [corners[i] + np.linspace(0, 1, 200)[:, None] * (corners[(i + 1) % 4] - corners[i]) for i in range(4)]
        assert np.min(np.linalg.norm(np.vstack(edges), axis=1)) > 0.85


def test_boxes_do_not_overlap_each_other_or_the_workspace(cell):
    # separating-axis test on the opening rectangles (grown by the wall thickness) and the workspace
    def overlap(a, b):
        for poly in (a, b):
            for i in range(4):
                e = poly[(i + 1) % 4] - poly[i]
                n = np.array([-e[1], e[0]])
                pa, pb = a @ n, b @ n
                if pa.max() < pb.min() or pb.max() < pa.min():
                    return False
        return True

    ws = cell.workspace
    ws_rect = np.array([[ws.x[0], ws.y[0]], [ws.x[1], ws.y[0]], [ws.x[1], ws.y[1]], [ws.x[0], ws.y[1]]])
    b = cell.boxes
    outer = Boxes((b.size[0] + 2 * b.wall, b.size[1] + 2 * b.wall, b.size[2]), b.wall, b.targets, b.yaw)
    rects = [box_opening_corners(outer, k) for k in range(len(b.targets))]
    for i, a in enumerate(rects):
        assert not overlap(a, ws_rect)
        for b in rects[i + 1:]:
            assert not overlap(a, b)


def test_every_box_needs_a_feasible_release_with_10_percent_speed_margin(arm, cell):
    cfg = optimal_release(arm, cell.release.c_d, cell.release.c_h, cell.limits, cell.release.velocity_margin)
    speeds = [plan_release(p, cell.release.c_d, cell.release.c_h).speed for p in cell.boxes.targets]
    assert cfg.max_speed / max(speeds) - 1 >= 0.10


def write(tmp_path, text):
    p = tmp_path / "cell.toml"
    p.write_text(text)
    return p


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_cell(tmp_path / "nope.toml")


def test_corrupt_toml(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_cell(write(tmp_path, "name = \n[["))


@pytest.mark.parametrize("old,new,match", [
    ("\nc_d = 0.70", "\nc_d = nan", r"'release.c_d' = nan must be finite"),
    ("\nc_d = 0.70", "\nc_d = -0.70", r"'release.c_d' = -0.7 must be > 0"),
    ("\nc_d = 0.70", "\nc_d = 1.30", "inside the release circle"),
    ('profile = "ur5"', 'profile = "ur10"', "unknown limits profile"),
    ('name = "rg2"', 'name = "robotiq"', "unknown gripper"),
    ("x = [-0.45, 0.45]", "x = [0.45, -0.45]", "must be increasing"),
    ("x = [-0.45, 0.45]", "x = [-0.45]", r"'workspace.x' = \[-0.45\] must have shape"),
    ("dt = 0.002", "dt = 0.0023", "whole-Hz"),
    ("width = 640", "width = -640", "positive integer"),
    ("\nc_h = 0.04 ", "\nc_h = 'high' ", "must be numeric"),
    ("\nc_d = 0.70", '\nc_d = "0.70"', r"'release.c_d' = '0.70' must be numeric .* not quoted or a boolean"),
    ("\nc_d = 0.70", "\nc_d = true", r"'release.c_d' = True must be numeric"),
    ("x = [-0.45, 0.45]", 'x = [-0.45, "0.45"]', r"'workspace.x' = \[-0.45, '0.45'\] must be numeric"),
    ("wall_height", "wall_heigth", r"unknown key 'workspace.wall_heigth'; known in \[workspace\]: x, y, z_bottom"),
    ("position = [0.0, -1.45, 0.45]", "fov = 60\nposition = [0.0, -1.45, 0.45]", r"unknown key 'cameras.side.fov'"),
    ("\ntable_height", "\ntable_hieght", r"unknown key 'table_hieght'; known in the top level"),
    ("resolution = 0.005", "resolution = 0.3", r"'workspace.resolution' = 0.3 m makes a 2 x 3 px heightmap .* at "
                                              r"least 32 px along each side"),
    ("home = [2.8966, -2.2149, 2.2958", "home = [2.8966, -2.2149, 7.2958",
     r"'robot.home'\[2\] = 7.2958 rad is outside joint 2's range \[-3.1416, 3.1416\] rad of 'ur5'"),
    ("grasp_seed = [1.5708", "grasp_seed = [-9.0",
     r"'robot.grasp_seed'\[0\] = -9.0 rad is outside joint 0's range \[-6.2832, 6.2832\] rad"),
])
def test_bad_values_name_the_key_and_value(tmp_path, old, new, match):
    text = DEFAULT_CELL.read_text()
    assert old in text
    with pytest.raises(ConfigError, match=match):
        load_cell(write(tmp_path, text.replace(old, new, 1)))


def test_missing_key(tmp_path):
    text = DEFAULT_CELL.read_text().replace("\nc_h = 0.04", "\n", 1)
    with pytest.raises(ConfigError, match=r"missing key 'release\.c_h'"):
        load_cell(write(tmp_path, text))


def _with_boxes(text: str, targets: list, yaw: list) -> str:
    import re

    text = re.sub(r"^targets = \[.*?^\]", "targets = " + repr(targets), text, count=1, flags=re.M | re.S)
    return re.sub(r"^yaw = \[[^\]]*\]", "yaw = " + repr(yaw), text, count=1, flags=re.M)


@pytest.mark.parametrize("n", [1, 4, 13])
def test_any_number_of_boxes_from_one_up_loads(tmp_path, n):
    targets = [[float(np.cos(a)), float(np.sin(a)), 0.0] for a in np.linspace(-0.3, 2.8, n)]
    cell = load_cell(write(tmp_path, _with_boxes(DEFAULT_CELL.read_text(), targets, [0.0] * n)))
    assert cell.boxes.targets.shape == (n, 3) and cell.boxes.yaw.shape == (n,)


def test_no_boxes_or_mismatched_yaws_are_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"'boxes.targets' = \[\] must list at least one box"):
        load_cell(write(tmp_path, _with_boxes(DEFAULT_CELL.read_text(), [], [])))
    with pytest.raises(ConfigError, match=r"'boxes.targets' \(1\) and 'boxes.yaw' \(2\)"):
        load_cell(write(tmp_path, _with_boxes(DEFAULT_CELL.read_text(), [[1.0, 0.0, 0.0]], [0.0, 0.1])))
