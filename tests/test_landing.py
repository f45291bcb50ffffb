"""Landing tracking from the overhead camera (Sec. VI), scored against the simulator's truth."""

import json

import numpy as np
import pybullet as p
import pytest

from tossingbot.cell.sim_spec import build_sim_cell
from tossingbot.perception.landing import LandingThresholds, LandingTracker, during_times, flight_time

IN_BOX = ["ball", "cube", "rod", "hammer", "disc", "dumbbell", "screwdriver", "bracket"]
P_HAT_TOL = 0.03  # m: the median of the visible surface vs the centre of mass
BRACKET_TOL = 0.06  # the L-shaped bracket's centre of mass lies outside its material


def box_xy(sim, k: int, u: float, v: float) -> np.ndarray:
    """Base-frame (x, y) of box ``k``'s local point (u along its length, v across), m."""
    b = sim.spec.boxes[k]
    c, s = np.cos(b.yaw), np.sin(b.yaw)
    return np.array([b.x + c * u - s * v, b.y + s * u + c * v])


def truth_box(sim, body: int) -> int | None:
    pos, _ = sim.object_pose(body)
    k = sim.box_of(pos)
    return k if (k is not None and pos[2] < sim.spec.boxes[k].height + sim.spec.table_height) else None


def settle(sim, timeout: float = 3.0) -> None:
    t_end = sim.robot.time + timeout
    while sim.robot.time < t_end:
        sim.robot.wait(0.05)
        if all(np.linalg.norm(sim.object_velocity(b)) < 5e-3 for b in sim.objects):
            return


def teleport(sim, body: int, position) -> None:
    _, q = sim.object_pose(body)
    p.resetBasePositionAndOrientation(body, list(position), q.tolist(), physicsClientId=sim.client)
    p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=sim.client)


@pytest.fixture(params=[False, True], ids=["noise-off", "noise-on"])
def sim_and_tracker(request, cell):
    with build_sim_cell(seed=11, noise=request.param) as sim:
        yield sim, LandingTracker.from_cell(cell, sim.cameras["overhead"])


def test_an_object_in_each_box_is_found_in_that_box(sim_and_tracker):
    sim, tracker = sim_and_tracker
    cam = sim.cameras["overhead"]
    rng = np.random.default_rng(4)
    after = cam.read()
    for k in range(len(sim.spec.boxes)):
        name = IN_BOX[k % len(IN_BOX)]
        before = after  # the previous landing's "after" is this one's "before"
        u, v = rng.uniform(-0.04, 0.04), rng.uniform(-0.02, 0.02)
        body = sim.place_object(name, box_xy(sim, k, u, v), yaw=sim.spec.boxes[k].yaw + rng.uniform(-0.2, 0.2))
        settle(sim)
        after = cam.read()
        land = tracker.observe(before, after)
        pos, _ = sim.object_pose(body)
        assert truth_box(sim, body) == k
        assert land.box == k, (name, k, land)
        assert land.source == "after" and land.object_pixels >= 80
        assert land.p_hat[2] == pytest.approx(sim.spec.boxes[k].height + sim.spec.table_height)
        tol = BRACKET_TOL if name == "bracket" else P_HAT_TOL
        assert np.linalg.norm(land.p_hat[:2] - pos[:2]) < tol, (name, k, land.p_hat, pos)


def test_objects_on_the_table_beside_the_boxes_are_in_no_box(sim_and_tracker):
    sim, tracker = sim_and_tracker
    cam = sim.cameras["overhead"]
    spots = [(0.80, 0.0), (0.80, 20.0), (0.80, 40.0), (1.45, 0.0), (1.45, 25.0), (1.50, 40.0)]
    after = cam.read()
    for n, (r, az) in enumerate(spots):
        name = ["cube", "rod", "ball", "hammer", "disc", "dumbbell"][n]
        xy = r * np.array([np.cos(np.radians(az)), np.sin(np.radians(az))])
        before = after
        body = sim.place_object(name, xy, yaw=np.radians(az) + np.pi / 2)  # tangential: clear of the boxes
        settle(sim)
        after = cam.read()
        land = tracker.observe(before, after)
        pos, _ = sim.object_pose(body)
        assert truth_box(sim, body) is None
        assert land.seen and land.box is None, (name, xy, land)
        assert np.linalg.norm(land.p_hat[:2] - pos[:2]) < P_HAT_TOL
        assert land.p_hat[2] == pytest.approx(sim.spec.table_height)


def test_a_rod_bridging_an_opening_is_not_in_the_box(cell):
    with build_sim_cell(seed=2) as sim:
        tracker = LandingTracker.from_cell(cell, sim.cameras["overhead"])
        before = sim.cameras["overhead"].read()
        xy = box_xy(sim, 3, 0.0, 0.0)
        body = sim.add_object("rod", [xy[0], xy[1], 0.02], yaw=sim.spec.boxes[3].yaw + np.pi / 2)
        settle(sim)
        land = tracker.observe(before, sim.cameras["overhead"].read())
        pos, _ = sim.object_pose(body)
        assert sim.box_of(pos) == 3 and pos[2] > 0  # resting on both long walls, above the opening
        assert truth_box(sim, body) is None and land.box is None
        assert land.seen and land.p_hat[2] > 0.01  # p_hat at its visible top, on the rims


def test_nothing_thrown_means_nothing_seen(sim_and_tracker):
    sim, tracker = sim_and_tracker
    cam = sim.cameras["overhead"]
    for _ in range(3):  # with noise on: independent noise in every frame, and no false detection
        land = tracker.observe(cam.read(), cam.read())
        assert land.box is None and land.p_hat is None and land.source is None
        assert land.changed_pixels < tracker.thresholds.min_pixels


def test_changes_in_the_picking_workspace_are_ignored(cell):
    with build_sim_cell(seed=1) as sim:
        tracker = LandingTracker.from_cell(cell, sim.cameras["overhead"])
        before = sim.cameras["overhead"].read()
        sim.place_object("cube", (0.40, -0.25))  # the bin's corner, in the overhead camera's view
        land = tracker.observe(before, sim.cameras["overhead"].read())
        assert not land.seen
        no_ignore = LandingTracker(cell.boxes.targets, cell.boxes.yaw, cell.boxes.size, cell.table_height,
                                   sim.cameras["overhead"].intrinsics, sim.cameras["overhead"].extrinsics)
        assert no_ignore.observe(before, sim.cameras["overhead"].read()).seen


def test_a_moved_older_object_is_not_taken_for_the_thrown_one(cell):
    with build_sim_cell(seed=5) as sim:
        cam = sim.cameras["overhead"]
        tracker = LandingTracker.from_cell(cell, cam)
        old = sim.place_object("rod", box_xy(sim, 8, 0.0, 0.0), yaw=sim.spec.boxes[8].yaw)
        settle(sim)
        before = cam.read()
        teleport(sim, old, [*box_xy(sim, 7, 0.05, 0.0), -0.185])  # knocked into another box
        only_moved = tracker.observe(before, cam.read())
        assert not only_moved.seen and only_moved.moved_regions == 1
        new = sim.place_object("ball", box_xy(sim, 2, 0.0, 0.0))
        settle(sim)
        land = tracker.observe(before, cam.read())
        assert truth_box(sim, new) == 2 and land.box == 2 and land.moved_regions == 1


def test_a_landing_hidden_by_a_wall_is_found_in_the_frames_during_the_fall(cell):
    with build_sim_cell(seed=6) as sim:
        cam = sim.cameras["overhead"]
        tracker = LandingTracker.from_cell(cell, cam)
        before = cam.read()
        ball = sim.add_object("ball", [*box_xy(sim, 0, 0.0, 0.0), -0.1])  # falling through box 0's opening
        during = [cam.read()]
        teleport(sim, ball, [*box_xy(sim, 0, 0.0, 0.054), -0.18])  # against the camera-side wall
        settle(sim)
        after = cam.read()
        assert truth_box(sim, ball) == 0
        hidden = tracker.observe(before, after)
        assert not hidden.seen and hidden.changed_pixels == 0  # the 20 cm wall hides it from the camera
        land = tracker.observe(before, after, during=during)
        assert land.box == 0 and land.source == "during"
        # an object seen only in flight, above the boxes, is not a landing
        teleport(sim, ball, [*box_xy(sim, 3, 0.0, 0.0), 0.10])
        flying = cam.read()
        assert not tracker.observe(before, before, during=[flying]).seen


def test_thresholds_and_inputs_are_validated(cell):
    with pytest.raises(ValueError, match="smooth"):
        LandingThresholds(smooth=4)
    with pytest.raises(ValueError, match="depth_change"):
        LandingThresholds(depth_change=-0.01)
    with pytest.raises(ValueError, match="min_pixels"):
        LandingThresholds(min_pixels=0)
    args = dict(targets=cell.boxes.targets, yaws=cell.boxes.yaw, size=cell.boxes.size, table_height=-0.2,
                intrinsics=np.diag([600.0, 600.0, 1.0]), cam_to_base=np.eye(4))
    with pytest.raises(ValueError, match="yaws"):
        LandingTracker(**(args | {"yaws": cell.boxes.yaw[:3]}))
    with pytest.raises(ValueError, match="size"):
        LandingTracker(**(args | {"size": (0.25, 0.15)}))
    with pytest.raises(ValueError, match="4x4"):
        LandingTracker(**(args | {"cam_to_base": np.eye(3)}))

    class Uncalibrated:
        intrinsics, extrinsics = np.eye(3), None

    with pytest.raises(ValueError, match="extrinsics"):
        LandingTracker.from_cell(cell, Uncalibrated())


def test_during_frame_schedule():
    t = flight_time([0.7, 0.0, 0.04], [1.2, 0.0, 1.2], 0.0, g=9.81)
    z = 0.04 + 1.2 * t - 0.5 * 9.81 * t * t
    assert t > 0 and z == pytest.approx(0.0, abs=1e-9)
    times = during_times([0.7, 0.0, 0.04], [1.2, 0.0, 1.2], 0.0)
    assert times[0] == pytest.approx(0.5 * t) and np.allclose(np.diff(times), 0.05)
    assert 0.8 * t + 1.0 - 0.05 < times[-1] <= 0.8 * t + 1.0 + 1e-9  # to 1 s after 0.8 x the flight time
    with pytest.raises(ValueError, match="never reaches"):
        flight_time([0, 0, 0.0], [1, 0, 0.1], 1.0)


@pytest.mark.slow
def test_landing_accuracy_on_real_throws(tmp_path, capsys):
    from tossingbot.cli import main

    out = tmp_path / "landing.json"  # docs/BENCHMARKS.md: `tossingbot bench landing --throws 200` for the figure
    assert main(["bench", "landing", "--throws", "1", "--seed", "3", "--json", str(out)]) == 0
    assert "box == truth: 1/1" in capsys.readouterr().out
    rep = json.loads(out.read_text())
    assert rep["n_throws"] == 1 and rep["box_accuracy"] == 1.0
    for r in rep["throws"]:
        assert r["correct"] and r["n_during"] > 0


def test_the_label_point_is_the_landed_box_target_or_the_rest_point():
    from tossingbot.learning.labels import label_point
    from tossingbot.perception.landing import Landing

    targets = np.array([[0.9, 0.1, 0.0], [1.2, 0.3, 0.0]])
    in_box = Landing(1, np.array([1.25, 0.33, 0.0]), 400)
    elsewhere = Landing(None, np.array([0.7, 0.2, -0.2]), 300)
    np.testing.assert_array_equal(label_point(in_box, targets), targets[1])  # default: the paper's estimate
    np.testing.assert_array_equal(label_point(in_box, targets, "rest"), in_box.p_hat)
    np.testing.assert_array_equal(label_point(elsewhere, targets, "box"), elsewhere.p_hat)
    assert label_point(Landing(None, None, 0), targets) is None
    point = label_point(in_box, targets)
    point[0] = 5.0  # a copy: the caller may not change the cell's targets through it
    assert targets[1, 0] == 1.2
    np.testing.assert_array_equal(label_point(in_box, targets, "crossing"), targets[1])  # without the fall frames
    with pytest.raises(ValueError, match=r"landing_estimate must be one of \('box', 'rest', 'crossing'\), got 'x'"):
        label_point(in_box, targets, "x")


def test_the_crossing_of_the_target_height_is_read_from_the_fall_frames(cell):
    """``LandingTracker.crossing``: a ball moved along a 63-degree descent beside the boxes; the crossing of the box
    tops' height is interpolated between the last frame that sees it above and the first below, from wherever the
    planned flight time points into the frames."""
    with build_sim_cell(seed=6) as sim:
        cam = sim.cameras["overhead"]
        tracker = LandingTracker.from_cell(cell, cam)
        h = float(cell.boxes.targets[0, 2])
        before = cam.read()
        ball = sim.add_object("ball", [1.47, 0.0, h + 0.10])
        dz = np.array([0.10, 0.05, 0.0, -0.05, -0.10, -0.15])  # the ball's centre relative to the height
        start = np.array([1.52, 0.0, h])  # past box 7, off every box
        path = start + np.c_[-0.5 * dz, np.zeros_like(dz), dz]  # 0.5 m out per metre down
        assert all(sim.box_of(point) is None for point in path)
        during = []
        for point in path:
            teleport(sim, ball, point)
            during.append(cam.read())
        times = 0.05 * np.arange(len(dz))
        found = [tracker.crossing(before, during, times, h, t_flight) for t_flight in (0.0, 0.12, 0.25)]
        for est in found:  # the visible top crosses about a radius before the centre does
            assert est is not None and est[2] == h
            assert np.linalg.norm(est[:2] - start[:2]) < 0.03, est
            np.testing.assert_allclose(est, found[0])
        assert tracker.crossing(before, during[:2], times[:2], h, 0.0) is None  # never seen below it
        assert tracker.crossing(before, during[3:], times[3:], h, 0.2) is None  # low from the first frame on
        assert tracker.crossing(before, [], [], h, 0.3) is None
        with pytest.raises(ValueError, match="6 frames during the fall but 5 times"):
            tracker.crossing(before, during, times[:5], h, 0.1)
