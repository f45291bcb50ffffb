import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planning.ballistics import landing_point
from planning.errors import InfeasibleThrow, InvalidInput, ReleaseSpeedTooHigh
from planning.kinematics import fk, jacobian
from planning.release import optimal_release
from planning.segments import _ruckig_input, _ruckig_solve, _sample_ruckig, _sample_ruckig_loop
from planning.throw import ThrowInput, plan_throw, throw_start
from tossingbot.bench.planners import landing_zone_targets, random_post_grasp_states
from tossingbot.cell.arm import post_grasp_state, throw_input

LATENCY = 0.06


def inp(cell, **kw) -> ThrowInput:
    """The sim cell's throw input with the test latency; ``kw`` overrides fields."""
    return ThrowInput(**{"limits": cell.limits, "c_d": 0.7, "c_h": 0.04, "release_latency": LATENCY, **kw})


def check_release(arm, cell, plan, target):
    """The acceptance checks on one planned throw."""
    tr = plan.trajectory
    k = tr.events["release"]
    T = fk(arm, tr.q[k])
    v = jacobian(arm, tr.q[k])[:3] @ tr.qd[k]
    assert np.linalg.norm(T[:3, 3] - plan.release.position) < 1e-3  # 1 mm
    assert np.linalg.norm(v - plan.release.velocity) / plan.release.speed < 0.005  # 0.5 %
    assert np.allclose(tr.qdd[k], 0.0, atol=1e-9)
    assert tr.events["gripper_open_command"] == k - round(LATENCY / tr.dt)
    assert np.all(tr.qd[-1] == 0) and tr.events["stop"] == len(tr.q) - 1
    # the fingers' axis (tool y) is orthogonal to the vertical throw plane
    n = np.cross(plan.release.velocity, [0.0, 0.0, 1.0])
    assert abs(np.dot(T[:3, 1], n / np.linalg.norm(n))) > 1 - 1e-9
    # the ballistic release lands on the target
    assert np.linalg.norm(landing_point(plan.release.position, plan.release.velocity, target[2]) - target) < 1e-9
    tr.validate(cell.limits, check_jerk=plan.backend == "ruckig")


@pytest.mark.parametrize("backend", ["ruckig", "toppra"])
def test_every_box_of_the_sim_cell(arm, cell, backend):
    q0 = post_grasp_state(cell, arm)
    for target in cell.boxes.targets:
        plan = plan_throw(arm, throw_input(cell, release_latency=LATENCY, backend=backend), target, q0)
        check_release(arm, cell, plan, target)
        assert plan.speed_margin >= 0.10  # the cell is laid out for a 10 % speed margin
        # the curl dips below the release height, but the TCP stays above the table
        assert min(fk(arm, q)[2, 3] for q in plan.trajectory.q[::5]) > cell.table_height + 0.05


@settings(max_examples=200, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**31 - 1), st.booleans())
def test_random_targets_and_moving_start_states_ruckig(arm, cell, seed, moving):
    rng = np.random.default_rng(seed)
    target = landing_zone_targets(cell, 1, rng)[0]
    q0 = random_post_grasp_states(cell, 1, rng)[0]
    qd0 = rng.uniform(-1.0, 1.0, 6) if moving else None
    qdd0 = rng.uniform(-3.0, 3.0, 6) if moving else None
    plan = plan_throw(arm, throw_input(cell, release_latency=LATENCY), target, q0, qd0, qdd0)
    check_release(arm, cell, plan, target)
    np.testing.assert_allclose(plan.trajectory.q[0], q0, atol=1e-12)
    if moving:
        np.testing.assert_allclose(plan.trajectory.qd[0], qd0, atol=1e-9)


@settings(max_examples=40, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**31 - 1))
def test_random_targets_and_start_states_toppra(arm, cell, seed):
    rng = np.random.default_rng(seed)
    target = landing_zone_targets(cell, 1, rng)[0]
    q0 = random_post_grasp_states(cell, 1, rng)[0]
    plan = plan_throw(arm, throw_input(cell, release_latency=LATENCY, backend="toppra"), target, q0)
    check_release(arm, cell, plan, target)
    np.testing.assert_allclose(plan.trajectory.q[0], q0, atol=1e-12)


def test_from_the_curled_throw_start_both_backends_agree_on_the_release(arm, cell):
    target = cell.boxes.targets[9]
    first = plan_throw(arm, inp(cell, release_latency=0.0), target, post_grasp_state(cell, arm))
    q_start = throw_start(first.q_release, first.qd_release, cell.limits)
    for backend in ("ruckig", "toppra"):
        plan = plan_throw(arm, inp(cell, backend=backend), target, q_start)
        check_release(arm, cell, plan, target)
        np.testing.assert_allclose(plan.q_release, first.q_release, atol=1e-12)
        assert plan.trajectory.event_time("release") < first.trajectory.event_time("release")


def test_release_configuration_is_the_lp_optimum(arm, cell):
    cfg = optimal_release(arm, 0.7, 0.04, cell.limits)
    qd = cfg.qd_per_speed * cfg.max_speed
    assert np.all(np.abs(qd) <= cell.limits.velocity * 0.95 + 1e-9)
    assert np.isclose(np.max(np.abs(qd) / cell.limits.velocity), 0.95)  # some joint is at its reserve
    J = jacobian(arm, cfg.q)
    np.testing.assert_allclose(J[:3] @ cfg.qd_per_speed, np.array([1, 0, 1]) / np.sqrt(2), atol=1e-9)
    assert np.linalg.norm(np.cross(J[3:] @ cfg.qd_per_speed, [0, 1, 0])) < 1e-9  # pitch about the finger axis
    np.testing.assert_allclose(fk(arm, cfg.q)[:3, 3], [0.7, 0, 0.04], atol=1e-9)


def test_overspeed_raises_with_the_maximum_feasible_speed(arm, cell):
    q0 = post_grasp_state(cell, arm)
    cfg = optimal_release(arm, 0.7, 0.04, cell.limits)
    with pytest.raises(ReleaseSpeedTooHigh, match=f"maximum feasible release speed {cfg.max_speed:.4f} m/s") as e:
        plan_throw(arm, inp(cell), [2.5, 0.3, 0.0], q0)
    assert e.value.max_speed == pytest.approx(cfg.max_speed)
    with pytest.raises(ReleaseSpeedTooHigh):
        plan_throw(arm, inp(cell), cell.boxes.targets[0], q0, speed=cfg.max_speed * 1.01)


@pytest.mark.parametrize("kwargs,fields,err,match", [
    ({"target": [np.nan, 1.0, 0.0]}, {}, InvalidInput, "target"),
    ({"target": [0.3, 0.3, 0.0]}, {}, InfeasibleThrow, "release circle"),
    ({"start_q": [0, np.nan, 0, 0, 0, 0]}, {}, InvalidInput, "start_q"),
    ({"start_q": [0, 0, 4.0, 0, 0, 0]}, {}, InvalidInput, r"start_q\[2\] = 4.0000 rad is outside"),
    ({"start_qd": [0, 0, 0, np.inf, 0, 0]}, {}, InvalidInput, "start_qd"),
    ({"start_qd": [0.1, 0, 0, 0, 0, 0]}, {"backend": "toppra"}, InvalidInput, "plans from rest"),
    ({}, {"release_latency": 5.0}, InvalidInput, "longer than the motion"),
    ({"speed": float("nan")}, {}, InvalidInput, "release speed"),
    ({"speed": "fast"}, {}, InvalidInput, r"release speed must be a number of m/s .* got 'fast'"),
    ({"start_qd": [1e6, 0, 0, 0, 0, 0]}, {}, InvalidInput, r"start_qd\[0\] = 1000000.0000 rad/s is beyond the joint's"),
    ({"start_qdd": [1000, 0, 0, 0, 0, 0]}, {}, InvalidInput, r"start_qdd\[0\] = 1000.0000 rad/s\^2 is beyond"),
])
def test_bad_inputs_raise_documented_errors(arm, cell, kwargs, fields, err, match):
    args = {"target": cell.boxes.targets[0], "start_q": post_grasp_state(cell, arm)}
    args.update(kwargs)
    with pytest.raises(err, match=match):
        plan_throw(arm, inp(cell, **fields), **args)


@pytest.mark.parametrize("fields,match", [
    ({"backend": "rrt"}, r"unknown throw backend 'rrt'"),
    ({"release_latency": -0.1}, r"release_latency = -0\.1 s must be >= 0 s"),
    ({"release_latency": float("nan")}, r"release_latency must be finite"),
    ({"dt": 0.0}, r"dt = 0\.0 s must be in \(0, 0\.1\] s"),
    ({"dt": 0.5}, r"dt = 0\.5 s must be in \(0, 0\.1\] s"),
    ({"c_d": -0.7}, r"c_d = -0\.7 m must be > 0 m"),
    ({"c_h": float("inf")}, r"c_h must be finite"),
    ({"gravity": 0.0}, r"gravity = 0\.0 m/s\^2 must be > 0"),
    ({"velocity_margin": 1.0}, r"velocity_margin = 1\.0 must be in \[0, 1\)"),
    ({"min_tcp_height": float("nan")}, r"min_tcp_height must be finite"),
    ({"c_d": "far"}, r"c_d must be a number, got 'far'"),
    ({"limits": None}, r"limits must be a JointLimits"),
])
def test_a_bad_throw_input_is_refused_on_construction_naming_the_value_and_the_limit(cell, fields, match):
    with pytest.raises(InvalidInput, match=match):
        inp(cell, **fields)


def test_a_release_configuration_for_other_constants_is_refused(arm, cell):
    cfg = optimal_release(arm, 0.7, 0.04, cell.limits)
    assert inp(cell, release_cfg=cfg).release_configuration(arm) is cfg
    with pytest.raises(InvalidInput, match=r"release_cfg was computed for c_h = 0\.04, not this input's c_h = 0\.1"):
        inp(cell, c_h=0.1, release_cfg=cfg)
    with pytest.raises(InvalidInput, match=r"computed for velocity_margin = 0\.05, not this input's velocity_margin"):
        inp(cell, velocity_margin=0.1, release_cfg=cfg)
    with pytest.raises(InvalidInput, match="needs a ThrowInput"):
        plan_throw(arm, cell.limits, cell.boxes.targets[0], post_grasp_state(cell, arm))


def test_the_cell_builder_takes_everything_from_the_cell_and_the_latency_from_the_gripper(cell):
    from planning.tool import gripper_geometry

    t = throw_input(cell)
    assert (t.c_d, t.c_h, t.dt, t.gravity, t.velocity_margin) == (
        cell.release.c_d, cell.release.c_h, cell.dt, cell.release.gravity, cell.release.velocity_margin)
    assert t.limits == cell.limits and t.backend == "ruckig" and t.min_tcp_height is None
    assert t.release_latency == gripper_geometry(cell.gripper).open_latency
    assert throw_input(cell, release_latency=0.01).release_latency == 0.01


def test_vectorised_ruckig_sampling_matches_ruckig(cell):
    rng = np.random.default_rng(7)
    for _ in range(50):
        inp = _ruckig_input(rng.uniform(-3, 3, 6), rng.uniform(-1, 1, 6), rng.uniform(-5, 5, 6), cell.limits)
        inp.target_position = rng.uniform(-3, 3, 6)
        inp.target_velocity = rng.uniform(-2, 2, 6)
        inp.target_acceleration = np.zeros(6)
        traj = _ruckig_solve(inp, 0.002, "test")
        n = int(round(traj.duration / 0.002))
        for a, b in zip(_sample_ruckig(traj, 0.002), _sample_ruckig_loop(traj, np.arange(n + 1) * 0.002), strict=True):
            np.testing.assert_allclose(a, b, atol=1e-9)


def test_a_throw_below_the_allowed_tcp_height_is_infeasible(arm, cell):
    q0 = post_grasp_state(cell, arm)
    ok = plan_throw(arm, inp(cell, min_tcp_height=cell.table_height + 0.03), cell.boxes.targets[3], q0)
    assert min(fk(arm, q)[2, 3] for q in ok.trajectory.q) > cell.table_height + 0.03 - 0.01
    with pytest.raises(InfeasibleThrow, match=r"below the allowed 0\.030 m"):  # the curl dips below the release
        plan_throw(arm, inp(cell, min_tcp_height=0.03), cell.boxes.targets[3], q0)
