import numpy as np
import pytest

from planning.errors import InvalidInput, Unreachable
from planning.grasp import fingers_inside_walls, plan_grasp, plan_transfer, top_down_orientation
from planning.kinematics import fk


def line_deviation(P):
    a, b = P[0], P[-1]
    u = (b - a) / np.linalg.norm(b - a)
    d = P - a
    return float(np.max(np.linalg.norm(d - np.outer(d @ u, u), axis=1)))


@pytest.mark.parametrize("x,theta", [([0.0, -0.5, -0.18], 0.3), ([0.3, -0.7, -0.19], -2.0),
                                     ([-0.4, -0.3, -0.17], 1.2)])
def test_top_down_grasp_primitive(arm, cell, x, theta):
    x = np.array(x)
    g = plan_grasp(arm, cell.limits, cell.home, x, theta)
    tr, ev = g.trajectory, g.trajectory.events
    assert ev["approach_start"] < ev["gripper_close_command"] < ev["lift_start"] < ev["lift_end"] == len(tr.q) - 1
    # the TCP meets x when the close command goes out, and holds there while the fingers close
    np.testing.assert_allclose(fk(arm, tr.q[ev["gripper_close_command"]])[:3, 3], x, atol=1e-9)
    held = tr.q[ev["gripper_close_command"]:ev["lift_start"] + 1]
    assert np.ptp(held, axis=0).max() == 0.0
    assert (ev["lift_start"] - ev["gripper_close_command"]) * tr.dt >= arm.gripper.close_time
    # approach along gravity and lift 10 cm, both on straight lines (< 0.1 mm off)
    P_app = np.array([fk(arm, q)[:3, 3] for q in tr.q[ev["approach_start"]:ev["gripper_close_command"] + 1]])
    P_lift = np.array([fk(arm, q)[:3, 3] for q in tr.q[ev["lift_start"]:]])
    assert line_deviation(P_app) < 1e-4 and line_deviation(P_lift) < 1e-4
    np.testing.assert_allclose(P_app[0], x + np.array([0, 0, 0.15]), atol=1e-9)
    np.testing.assert_allclose(P_lift[-1], x + np.array([0, 0, 0.10]), atol=1e-9)
    # top-down with the fingers along theta (or theta + pi: the gripper is symmetric)
    R = fk(arm, g.q_grasp)[:3, :3]
    np.testing.assert_allclose(R[:, 2], [0, 0, -1], atol=1e-9)
    assert abs(np.dot(R[:, 1], [np.cos(theta), np.sin(theta), 0])) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(R, top_down_orientation(g.theta), atol=1e-9)
    # TCP speed cap on the straight segments
    v = np.linalg.norm(np.diff(P_app, axis=0), axis=1) / tr.dt
    assert v.max() <= 0.5 * 1.01
    tr.validate(cell.limits)
    assert np.all(tr.qd[-1] == 0)


def test_grasp_out_of_reach_raises(arm, cell):
    with pytest.raises(Unreachable, match="pre-grasp pose"):
        plan_grasp(arm, cell.limits, cell.home, [0.45, -0.85, -0.18], 0.0)


@pytest.mark.parametrize("kwargs,match", [({"position": [0, np.nan, 0]}, "grasp position"),
                                          ({"theta": np.inf}, "theta"),
                                          ({"lift_height": -0.1}, "lift_height"),
                                          ({"close_time": -1.0}, "close_time"),
                                          ({"dt": float("nan")}, r"dt must be a control period in \(0, 0.1\] s"),
                                          ({"dt": 0.0}, r"dt must be a control period"),
                                          ({"start_qd": [9.0, 0, 0, 0, 0, 0]},
                                           r"start_qd\[0\] = 9.0000 rad/s is beyond the joint's limit \+-3.1416"),
                                          ({"start_qdd": [0, 0, 0, 0, 0, 1e3]},
                                           r"start_qdd\[5\] = 1000.0000 rad/s\^2 is beyond the joint's limit")])
def test_grasp_bad_inputs(arm, cell, kwargs, match):
    args = {"position": [0.0, -0.5, -0.18], "theta": 0.0}
    args.update(kwargs)
    with pytest.raises(InvalidInput, match=match):
        plan_grasp(arm, cell.limits, cell.home, **args)


def test_transfer_is_rest_to_rest_and_jerk_limited(cell):
    q1 = cell.home + np.array([1.0, -0.3, 0.4, 0.2, -0.5, 2.0])
    tr = plan_transfer(cell.home, q1, cell.limits)
    np.testing.assert_allclose(tr.q[-1], q1, atol=1e-12)
    assert np.all(tr.qd[[0, -1]] == 0)
    tr.validate(cell.limits, check_jerk=True)


def test_fingers_inside_walls_geometry():
    """Open RG2 fingers: half-extent 0.055 + 0.008 m along the closing axis, 0.011 m across, +1 cm margin."""
    xb, yb, top = (-0.45, 0.45), (-0.85, -0.15), -0.14
    a, b, m = 0.063, 0.011, 0.01
    th = np.array([0.0, np.pi / 2, np.pi / 4])
    # a grasp 1 mm inside the limit for theta = 0 along x, low in the bin
    x = np.array(0.45 - a - m - 0.001)
    assert fingers_inside_walls(x, -0.5, -0.19, th, xb, yb, top).tolist() == [True, True, True]
    # 3 cm from the near wall (y = -0.15): only fingers closing along x fit
    assert fingers_inside_walls(0.0, -0.18, -0.19, th, xb, yb, top).tolist() == [True, False, False]
    assert not fingers_inside_walls(0.45 - a - m + 0.001, -0.5, -0.19, [0.0], xb, yb, top)[0]
    assert not fingers_inside_walls(0.0, -0.15 - 0.001 + b + m, -0.19, [0.0], xb, yb, top)[0]
    # above the walls every grasp is clear
    assert fingers_inside_walls(0.44, -0.16, top + m, th, xb, yb, top).all()
    # vectorised over a grid and rotations: shape (R, H, W)
    X, Y = np.meshgrid(np.linspace(-0.45, 0.45, 5), np.linspace(-0.85, -0.15, 4))
    assert fingers_inside_walls(X, Y, np.full_like(X, -0.19), th, xb, yb, top).shape == (3, 4, 5)


def test_gripper_geometry_matches_the_simulated_fingers():
    from drivers.pybullet.assets import FINGER_DEPTH, FINGER_THICKNESS
    from planning.tool import RG2

    assert (RG2.finger_thickness, RG2.finger_depth) == (FINGER_THICKNESS, FINGER_DEPTH)


def test_a_grasp_planned_from_a_moving_state_starts_in_it(arm, cell):
    """The turn from the way home: the move to the pre-grasp pose starts at the given velocity and acceleration,
    jerk-limited, and the rest of the primitive is the one planned from rest."""
    way = plan_transfer(cell.home, cell.grasp_seed, cell.limits, cell.dt)
    k = len(way.q) // 2
    q0, qd0, qdd0 = way.q[k], way.qd[k], way.qdd[k]
    assert np.abs(qd0).max() > 0.5
    x = np.array([0.0, -0.5, -0.18])
    g = plan_grasp(arm, cell.limits, q0, x, 0.3, ik_seed=cell.grasp_seed, start_qd=qd0, start_qdd=qdd0)
    tr = g.trajectory
    np.testing.assert_allclose(tr.q[0], q0, atol=1e-9)
    np.testing.assert_allclose(tr.qd[0], qd0, atol=1e-6)
    tr.validate(cell.limits)
    at_rest = plan_grasp(arm, cell.limits, q0, x, 0.3, ik_seed=cell.grasp_seed)
    np.testing.assert_allclose(g.q_grasp, at_rest.q_grasp, atol=1e-9)
    assert g.theta == at_rest.theta
    with pytest.raises(InvalidInput, match="start_qd"):
        plan_grasp(arm, cell.limits, q0, x, 0.3, start_qd=[0, np.nan, 0, 0, 0, 0])


def test_a_grasp_that_runs_into_its_descent_passes_the_pre_grasp_moving_down(arm, cell):
    x = np.array([0.0, -0.5, -0.18])
    stop = plan_grasp(arm, cell.limits, cell.home, x, 0.3, ik_seed=cell.grasp_seed)
    run = plan_grasp(arm, cell.limits, cell.home, x, 0.3, ik_seed=cell.grasp_seed, approach_speed=0.5)
    tr, ev = run.trajectory, run.trajectory.events
    tr.validate(cell.limits)
    k = ev["approach_start"]
    np.testing.assert_allclose(fk(arm, tr.q[k])[:3, 3], x + np.array([0, 0, 0.15]), atol=1e-9)
    v = (fk(arm, tr.q[k + 1])[:3, 3] - fk(arm, tr.q[k - 1])[:3, 3]) / (2 * tr.dt)  # TCP velocity there
    np.testing.assert_allclose(v, [0, 0, -0.5], atol=0.02)
    P = np.array([fk(arm, q)[:3, 3] for q in tr.q[k:ev["gripper_close_command"] + 1]])
    assert line_deviation(P) < 1e-4 and np.max(np.linalg.norm(np.diff(P, axis=0), axis=1) / tr.dt) <= 0.5 + 1e-6
    np.testing.assert_allclose(P[-1], x, atol=1e-9)  # the fingers close at x, at rest
    np.testing.assert_array_equal(tr.qd[ev["gripper_close_command"]], 0.0)
    assert tr.duration < stop.trajectory.duration - 0.05
    with pytest.raises(InvalidInput, match="approach_speed"):
        plan_grasp(arm, cell.limits, cell.home, x, 0.3, approach_speed=0.6)


def test_a_descent_the_arm_cannot_stop_in_at_the_approach_speed_is_entered_slower(arm, cell):
    # a grasp high in the bin's far corner (from a training run's log): from 0.5 m/s the joints cannot stop the
    # TCP within the 15 cm descent (TOPP-RA: not controllable); half the speed can
    x, theta = np.array([-0.1975, -0.8325, -0.0591]), 1.9635
    g = plan_grasp(arm, cell.limits, cell.home, x, theta, ik_seed=cell.grasp_seed, approach_speed=0.5)
    g.trajectory.validate(cell.limits)
    assert g.approach_speed == 0.25
    np.testing.assert_allclose(fk(arm, g.q_grasp)[:3, 3], x, atol=1e-9)
    assert plan_grasp(arm, cell.limits, cell.home, np.array([0.0, -0.5, -0.18]), 0.3, ik_seed=cell.grasp_seed,
                      approach_speed=0.5).approach_speed == 0.5
