"""Heightmaps (Sec. III-A): the grid convention, RGB-D projection, empty cells, normalisation statistics."""

import json
import time

import numpy as np
import pybullet as p
import pytest

from drivers.interface import CameraIntrinsics
from tossingbot.bench.heightmap_stats import DEFAULT_STATS, record_sim_heightmap_stats
from tossingbot.perception.heightmap import (
    HeightmapSpec,
    HeightmapStats,
    HeightmapStatsError,
    heightmap_from_rgbd,
    normalise,
    pixel_to_point,
    point_to_pixel,
    record_heightmap_stats,
)


@pytest.fixture(scope="module")
def spec():
    from tossingbot.cell.config import load_cell

    return HeightmapSpec.from_workspace(load_cell().workspace)


# ------------------------------------------------------------------------------------------------ grid
def test_default_grid_is_180_by_140_at_5_mm(spec):
    assert spec.shape == (140, 180)
    assert spec.x == (-0.45, 0.45) and spec.y == (-0.85, -0.15)
    assert spec.z_bottom == -0.20 and spec.resolution == 0.005


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"x": (0.0, 0.101)}, "whole number"),
    ({"y": (0.2, 0.1)}, "increasing"),
    ({"resolution": 0.0}, "resolution"),
    ({"max_height": -1.0}, "max_height"),
    ({"z_bottom": float("nan")}, "finite"),
])
def test_spec_rejects_bad_grids(kwargs, match):
    args = {"x": (0.0, 0.1), "y": (0.0, 0.1), "z_bottom": 0.0, "resolution": 0.005} | kwargs
    with pytest.raises(ValueError, match=match):
        HeightmapSpec(**args)


def test_pixel_centres_follow_the_convention(spec):
    x, y, z = pixel_to_point(spec, 0, 0, 0.03)
    assert (x, y, z) == pytest.approx((-0.45 + 0.0025, -0.85 + 0.0025, -0.17))
    x, y, _ = pixel_to_point(spec, 139, 179)
    assert (x, y) == pytest.approx((0.45 - 0.0025, -0.15 - 0.0025))
    assert point_to_pixel(spec, -0.45 + 0.0025 + 0.005 * 7, -0.85 + 0.0025 + 0.005 * 3) == (3, 7)


def test_pixel_point_round_trips(spec, rng):
    rows, cols = spec.shape
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    pts = pixel_to_point(spec, i, j, np.full(i.shape, 0.01))
    assert pts.shape == (rows, cols, 3)
    ii, jj = point_to_pixel(spec, pts[..., 0], pts[..., 1])
    assert np.array_equal(ii, i) and np.array_equal(jj, j)
    xy = np.column_stack([rng.uniform(*spec.x, 500), rng.uniform(*spec.y, 500)])
    ii, jj = point_to_pixel(spec, xy[:, 0], xy[:, 1])
    back = pixel_to_point(spec, ii, jj)
    assert np.all(np.abs(back[:, :2] - xy) <= spec.resolution / 2 + 1e-12)


def test_point_outside_the_workspace_is_an_error_unless_clipped(spec):
    with pytest.raises(ValueError, match=r"outside the heightmap bounds x \(-0.45, 0.45\)"):
        point_to_pixel(spec, 0.46, -0.5)
    with pytest.raises(ValueError, match="outside"):
        point_to_pixel(spec, np.array([0.0, 0.0]), np.array([-0.5, -0.1]))
    assert point_to_pixel(spec, 0.46, -0.9, clip=True) == (0, 179)


# ------------------------------------------------------------------------------------------------ synthetic RGB-D
K_TEST = CameraIntrinsics(640, 480, 616.0, 616.0, 320.0, 240.0)
FLOOR_RGB = (120, 110, 100)
BLOCK_RGB = (200, 30, 40)


def _top_down_scene(spec, block_xy=(0.10, -0.40), block_half=0.03, block_height=0.05, cam_xy=(0.0, -0.5),
                    cam_height=1.2):
    """A camera looking straight down at the floor (z_bottom) with a raised square block: depth by ray casting."""
    T = np.eye(4)
    T[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # x right = +x, image down = -y
    T[:3, 3] = [cam_xy[0], cam_xy[1], spec.z_bottom + cam_height]
    v, u = np.mgrid[0:K_TEST.height, 0:K_TEST.width]
    xn, yn = (u - K_TEST.cx) / K_TEST.fx, (v - K_TEST.cy) / K_TEST.fy
    d_top = cam_height - block_height
    top = np.column_stack([cam_xy[0] + xn.ravel() * d_top, cam_xy[1] - yn.ravel() * d_top]).reshape(*u.shape, 2)
    floor = np.column_stack([cam_xy[0] + xn.ravel() * cam_height,
                             cam_xy[1] - yn.ravel() * cam_height]).reshape(*u.shape, 2)

    def inside(q):
        return (np.abs(q[..., 0] - block_xy[0]) <= block_half) & (np.abs(q[..., 1] - block_xy[1]) <= block_half)

    depth = np.full(u.shape, cam_height, dtype=np.float32)
    color = np.empty((*u.shape, 3), dtype=np.uint8)
    color[:] = FLOOR_RGB
    depth[inside(floor) & ~inside(top)] = 0.0  # rays that hit the block's sides: leave them invalid
    depth[inside(top)] = d_top
    color[inside(top)] = BLOCK_RGB
    return color, depth, T


def test_synthetic_block_lands_on_the_right_cells(spec):
    color, depth, T = _top_down_scene(spec)
    hm = heightmap_from_rgbd(color, depth, K_TEST, T, spec)
    assert hm.color.shape == (140, 180, 3) and hm.color.dtype == np.uint8
    assert hm.height.shape == (140, 180) and hm.height.dtype == np.float32 and hm.valid.dtype == bool
    i0, j0 = point_to_pixel(spec, 0.10 - 0.025, -0.40 - 0.025)
    i1, j1 = point_to_pixel(spec, 0.10 + 0.025, -0.40 + 0.025)
    block = (slice(i0, i1 + 1), slice(j0, j1 + 1))
    assert np.allclose(hm.height[block], 0.05, atol=1e-4)
    assert np.all(hm.color[block] == BLOCK_RGB)
    far = np.ones(spec.shape, bool)
    far[i0 - 4:i1 + 5, j0 - 4:j1 + 5] = False
    covered = far & hm.valid
    assert covered.sum() > 0.5 * far.sum()
    assert np.abs(hm.height[covered]).max() < 1e-4 and np.all(hm.color[covered] == FLOOR_RGB)
    # the K matrix works as well as CameraIntrinsics
    hm2 = heightmap_from_rgbd(color, depth, K_TEST.matrix, T, spec)
    assert np.array_equal(hm2.height, hm.height)


def test_invalid_depth_out_of_bounds_and_clipping(spec):
    color, depth, T = _top_down_scene(spec, block_height=0.05)
    depth[:, :100] = 0.0
    depth[:, 100:110] = np.nan
    low = HeightmapSpec(spec.x, spec.y, spec.z_bottom, spec.resolution, max_height=0.02)
    hm = heightmap_from_rgbd(color, depth, K_TEST, T, low)
    assert np.isfinite(hm.height).all()
    assert hm.height.max() == pytest.approx(0.02)  # the 5 cm block is clipped to max_height
    # x < -0.45 + ... pixels with no depth: their columns are unobserved, height 0, invalid
    left_x = T[0, 3] + (110 - K_TEST.cx) / K_TEST.fx * 1.2
    j_left = point_to_pixel(low, left_x, -0.5)[1]
    assert not hm.valid[:, : j_left - 2].any() and np.all(hm.height[:, : j_left - 2] == 0)
    assert np.all(hm.color[:, : j_left - 2] == 0)
    # below the bottom is clipped to 0
    hm_low = heightmap_from_rgbd(color, depth + 0.01, K_TEST, T, spec)
    assert hm_low.height[hm_low.valid].min() == 0.0


def test_sampling_gaps_are_filled_but_large_holes_are_not(spec):
    color, depth, T = _top_down_scene(spec)
    hm0 = heightmap_from_rgbd(color, depth, K_TEST, T, spec, fill_radius=0)
    # punch a one-cell gap and a large hole into the depth image: pixels whose floor point is in them
    v, u = np.mgrid[0:480, 0:640]
    fx = T[0, 3] + (u - K_TEST.cx) / K_TEST.fx * 1.2
    fy = T[1, 3] - (v - K_TEST.cy) / K_TEST.fy * 1.2
    i, j = point_to_pixel(spec, fx, fy, clip=True)
    d = depth.copy()
    d[(i == 20) & (j == 30)] = 0.0
    d[(i >= 60) & (i < 70) & (j >= 30) & (j < 40)] = 0.0
    filled = heightmap_from_rgbd(color, d, K_TEST, T, spec)
    raw = heightmap_from_rgbd(color, d, K_TEST, T, spec, fill_radius=0)
    assert hm0.valid[20, 30] and not raw.valid[20, 30]
    assert filled.valid[20, 30] and filled.height[20, 30] == pytest.approx(0.0, abs=1e-4)
    assert np.all(filled.color[20, 30] == FLOOR_RGB)
    assert not filled.valid[62:68, 32:38].any()  # deeper than 1.5 cells inside the hole: left unobserved
    assert np.all(filled.height[62:68, 32:38] == 0) and np.all(filled.color[62:68, 32:38] == 0)
    assert filled.valid[60, 30:40].all()  # its rim is within reach of measured cells


def test_bad_inputs_name_the_problem(spec):
    color, depth, T = _top_down_scene(spec)
    with pytest.raises(ValueError, match="H x W x 3"):
        heightmap_from_rgbd(color[:, :, :2], depth, K_TEST, T, spec)
    with pytest.raises(ValueError, match="uint8"):
        heightmap_from_rgbd(color.astype(np.float32), depth, K_TEST, T, spec)
    with pytest.raises(ValueError, match="4x4"):
        heightmap_from_rgbd(color, depth, K_TEST, T[:3], spec)
    with pytest.raises(ValueError, match="not a rotation"):
        heightmap_from_rgbd(color, depth, K_TEST, T * 2, spec)
    with pytest.raises(ValueError, match="3x3"):
        heightmap_from_rgbd(color, depth, np.eye(4), T, spec)


def test_heightmap_is_vectorised_fast(spec):
    color, depth, T = _top_down_scene(spec)
    heightmap_from_rgbd(color, depth, K_TEST, T, spec)
    times = []
    for _ in range(5):
        t0 = time.process_time()  # CPU time: other jobs on the machine do not count
        heightmap_from_rgbd(color, depth, K_TEST, T, spec)
        times.append(time.process_time() - t0)
    assert np.median(times) < 0.1  # ~10 ms here; a loop over pixels would take seconds


# ------------------------------------------------------------------------------------------------ simulated cell
@pytest.fixture(scope="module")
def sim():
    from tossingbot.cell.sim_spec import build_sim_cell

    with build_sim_cell(seed=0) as s:
        yield s


def test_empty_bin_reads_height_zero(sim, spec):
    cam = sim.cameras["side"]
    f = cam.read()
    hm = heightmap_from_rgbd(f.color, f.depth, cam.intrinsics, cam.extrinsics, spec)
    assert hm.valid.mean() > 0.9  # the rest: the strip behind the bin's near wall (rows 0-10)
    # columns 0-1 and the last two: the side walls' inner faces, which stand on the bounds x0 and x1
    assert not hm.valid[:8, 2:-2].any() and hm.valid[15:].mean() > 0.99
    floor = hm.height[:, 2:-2][hm.valid[:, 2:-2]]
    assert np.median(floor) < 0.002
    assert np.mean(floor < 0.003) > 0.99  # exceptions: the arm at the image edge


@pytest.mark.parametrize("noise", [False, True])
def test_cube_at_a_known_position(spec, noise):
    from tossingbot.cell.sim_spec import build_sim_cell

    with build_sim_cell(seed=3, noise=noise) as s:
        body = s.place_object("cube", (0.10, -0.45), yaw=0.0)
        pos, quat = s.object_pose(body)
        assert abs(p.getEulerFromQuaternion(quat)[2]) < 0.02
        cam = s.cameras["side"]
        f = cam.read()
        rgba = np.array(p.getVisualShapeData(body, physicsClientId=s.client)[0][7][:3])
    hm = heightmap_from_rgbd(f.color, f.depth, cam.intrinsics, cam.extrinsics, spec)
    i0, j0 = point_to_pixel(spec, pos[0] - 0.015, pos[1] - 0.015)
    i1, j1 = point_to_pixel(spec, pos[0] + 0.015, pos[1] + 0.015)
    top = (slice(i0, i1 + 1), slice(j0, j1 + 1))
    assert hm.valid[top].all()
    assert np.all(np.abs(hm.height[top] - 0.04) <= 0.005)
    c = hm.color[top].reshape(-1, 3).astype(float)
    cos = (c @ rgba) / (np.linalg.norm(c, axis=1) * np.linalg.norm(rgba))
    assert np.all(cos > 0.99)  # the cube's colour (shaded by the renderer's light), not the floor's
    ii, jj = point_to_pixel(spec, pos[0] - 0.06, pos[1])  # 4 cm beside the cube: floor
    assert hm.valid[ii, jj] and hm.height[ii, jj] < 0.003


# ------------------------------------------------------------------------------------------------ normalisation
def test_stats_and_normalise(spec, rng):
    rows, cols = spec.shape
    maps = [(rng.integers(0, 256, (rows, cols, 3)).astype(np.uint8), rng.uniform(0, 0.1, (rows, cols)))
            for _ in range(4)]
    stats = record_heightmap_stats(maps, source="unit test")
    c = np.stack([m[0] for m in maps]).reshape(-1, 3) / 255.0
    h = np.stack([m[1] for m in maps]).ravel()
    assert stats.color_mean == pytest.approx(c.mean(0)) and stats.color_std == pytest.approx(c.std(0))
    assert stats.height_mean == pytest.approx(h.mean()) and stats.height_std == pytest.approx(h.std())
    assert stats.n_images == 4
    x = normalise(maps[0][0], maps[0][1], stats)
    assert x.shape == (4, rows, cols) and x.dtype == np.float32
    assert x[0, 5, 7] == pytest.approx((maps[0][0][5, 7, 0] / 255.0 - stats.color_mean[0]) / stats.color_std[0],
                                       rel=1e-5)
    assert x[3, 5, 7] == pytest.approx((maps[0][1][5, 7] - stats.height_mean) / stats.height_std, rel=1e-5)
    allx = np.stack([normalise(m[0], m[1], stats) for m in maps])
    assert np.allclose(allx.mean(axis=(0, 2, 3)), 0, atol=1e-4)
    assert np.allclose(allx.std(axis=(0, 2, 3)), 1, atol=1e-4)
    with pytest.raises(ValueError, match="no heightmaps"):
        record_heightmap_stats([])


def test_stats_json_round_trip(tmp_path):
    s = HeightmapStats((0.4, 0.35, 0.3), (0.17, 0.15, 0.13), 0.0036, 0.0117, n_images=100, source="x")
    path = s.save(tmp_path / "sub" / "stats.json")
    assert HeightmapStats.load(path) == s
    assert json.loads(path.read_text())["format"] == "tossingbot.heightmap_stats"


@pytest.mark.parametrize(("edit", "match"), [
    (lambda d: d.pop("height_std"), "'height_std'"),
    (lambda d: d.update(color_mean=[0.1, 0.2]), "'color_mean'"),
    (lambda d: d.update(color_std=[0.1, 0.0, 0.1]), "'color_std'"),
    (lambda d: d.update(height_mean="zero"), "'height_mean'"),
    (lambda d: d.update(height_std=float("nan")), "'height_std'"),
    (lambda d: d.update(format="something else"), "'format'"),
    (lambda d: d.update(version=99), "'version'"),
    (lambda d: d.update(n_images=-3), "'n_images'"),
])
def test_corrupt_stats_files_name_file_and_field(tmp_path, edit, match):
    d = HeightmapStats((0.4, 0.35, 0.3), (0.17, 0.15, 0.13), 0.0036, 0.0117).to_dict()
    edit(d)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(d))
    with pytest.raises(HeightmapStatsError, match=match) as e:
        HeightmapStats.load(path)
    assert str(path) in str(e.value)


def test_unreadable_stats_files(tmp_path):
    with pytest.raises(HeightmapStatsError, match="does not exist"):
        HeightmapStats.load(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(HeightmapStatsError, match=f"{bad}.*not valid JSON"):
        HeightmapStats.load(bad)
    bad.write_text("[1, 2]")
    with pytest.raises(HeightmapStatsError, match="JSON object"):
        HeightmapStats.load(bad)


def test_shipped_sim_stats_load_and_are_plausible():
    s = HeightmapStats.load(DEFAULT_STATS)
    assert s.n_images == 100
    assert all(0.2 < m < 0.6 for m in s.color_mean) and all(0.05 < v < 0.3 for v in s.color_std)
    assert 0.001 < s.height_mean < 0.02 and 0.005 < s.height_std < 0.05


def test_record_sim_stats_runs_and_is_deterministic():
    a = record_sim_heightmap_stats(n=2, seed=5, n_objects=6)
    b = record_sim_heightmap_stats(n=2, seed=5, n_objects=6)
    assert a == b and a.n_images == 2 and a.height_mean > 0
