import numpy as np
import pytest

from drivers.interface import CommandRejected, DeadlineMissed, ProtectiveStop
from drivers.streaming import StreamLimits, check_stream, stream_trajectory
from planning.limits import UR5_LIMITS
from planning.throw import ThrowInput, plan_throw
from tossingbot.cell.sim_spec import build_sim_cell

LIMITS = StreamLimits(UR5_LIMITS.position_min, UR5_LIMITS.position_max, UR5_LIMITS.velocity)


@pytest.fixture
def sim():
    s = build_sim_cell(seed=1)
    yield s
    s.close()


def throw_plan(sim, arm, cell):
    q0 = np.array(sim.robot.getActualQ())
    return plan_throw(arm, ThrowInput(cell.limits, c_d=0.7, c_h=0.04, release_latency=0.06), cell.boxes.targets[4], q0)


def test_a_planned_throw_streams_and_hits_its_release_state(sim, arm, cell):
    plan = throw_plan(sim, arm, cell)
    tr = plan.trajectory
    fired = []
    measured = {}

    def after(k):
        if k == tr.events["release"]:
            measured["pose"], measured["speed"] = sim.robot.getActualTCPPose(), sim.robot.getActualTCPSpeed()

    rep = stream_trajectory(sim.robot, tr.q, tr.dt, LIMITS, {tr.events["gripper_open_command"]:
                                                            [("open", lambda: fired.append(sim.robot.time))]},
                            realtime=False, after_tick=after)
    assert rep.ticks == len(tr.q) and rep.events == {"open": tr.events["gripper_open_command"]}
    assert rep.robot_time == pytest.approx(len(tr.q) * tr.dt, abs=1e-9)
    assert np.linalg.norm(np.array(measured["pose"][:3]) - plan.release.position) < 5e-3
    assert np.linalg.norm(np.array(measured["speed"][:3]) - plan.release.velocity) / plan.release.speed < 0.03
    sim.robot.wait(0.3)
    assert np.max(np.abs(sim.robot.getActualQd())) < 1e-2


@pytest.mark.parametrize("mutate,match", [
    (lambda q: q.__setitem__((5, 2), np.nan), "not finite"),
    (lambda q: q.__setitem__((7, 1), np.inf), "not finite"),
    (lambda q: q.__setitem__((slice(40, None), 2), 3.5), "outside"),
    (lambda q: q.__setitem__((slice(40, None), 0), q[40:, 0] + 0.05), "beyond"),
    (lambda q: q.__iadd__(0.01), "starts"),
])
def test_bad_streams_are_rejected_before_anything_moves(sim, arm, cell, mutate, match):
    q = throw_plan(sim, arm, cell).trajectory.q.copy()
    mutate(q)
    q_before, t_before = np.array(sim.robot.getActualQ()), sim.robot.time
    with pytest.raises(CommandRejected, match=match):
        stream_trajectory(sim.robot, q, 0.002, LIMITS, realtime=False)
    assert sim.robot.time == t_before
    np.testing.assert_array_equal(np.array(sim.robot.getActualQ()), q_before)


def test_shape_check():
    with pytest.raises(CommandRejected, match="N x 6"):
        check_stream(np.zeros((3, 5)), 0.002, LIMITS, np.zeros(6))


def test_protective_stop_mid_throw_leaves_the_arm_at_rest_and_raises(sim, arm, cell):
    tr = throw_plan(sim, arm, cell).trajectory
    k = tr.events["release"] - 40  # near full speed
    with pytest.raises(ProtectiveStop):
        stream_trajectory(sim.robot, tr.q, tr.dt, LIMITS, {k: [("stop", sim.robot.triggerProtectiveStop)]},
                          realtime=False)
    assert sim.robot.isProtectiveStopped()
    sim.robot.wait(0.5)
    assert np.max(np.abs(sim.robot.getActualQd())) < 1e-2


def test_a_stalled_stream_stops_the_arm(sim, arm, cell):
    """The client stops sending mid-throw (no servoStop): the controller holds the last target and the arm,
    moving at speed, comes to rest there."""
    tr = throw_plan(sim, arm, cell).trajectory
    k = tr.events["release"] - 10
    assert np.max(np.abs(tr.qd[k])) > 1.0  # it is moving fast
    for i in range(k):
        t = sim.robot.initPeriod()
        sim.robot.servoJ(tr.q[i].tolist(), 0, 0, tr.dt, 0.03, 1000)
        sim.robot.waitPeriod(t)
    last = tr.q[k - 1]
    sim.robot.step_period()  # the first period without a command
    np.testing.assert_array_equal(np.array(sim.robot.getTargetQ()), last)  # holds the last target at once
    sim.robot.wait(1.0)  # the wrists ring for ~0.5 s against their 28 N m limit before they settle
    assert np.max(np.abs(sim.robot.getActualQd())) < 1e-2
    assert np.max(np.abs(np.array(sim.robot.getActualQ()) - last)) < 0.05


def test_the_executor_detects_its_own_stall_and_stops(sim):
    q0 = np.array(sim.robot.getActualQ())
    q = np.tile(q0, (50, 1))
    ticks = iter(np.r_[np.arange(20) * 0.002, 1.0 + np.arange(100) * 0.002])  # a 1 s hiccup at tick 20
    with pytest.raises(DeadlineMissed, match="stalled"):
        stream_trajectory(sim.robot, q, 0.002, LIMITS, realtime=True, clock=lambda: next(ticks))


def test_refuses_to_start_in_a_protective_stop(sim):
    sim.robot.triggerProtectiveStop()
    with pytest.raises(ProtectiveStop):
        stream_trajectory(sim.robot, np.tile(sim.robot.getActualQ(), (5, 1)), 0.002, LIMITS, realtime=False)


def test_a_stream_continues_from_the_servo_target_not_the_sagging_measurement(sim):
    """An arm that lags its target (held load, contact) streams on from the target; the measured joints would
    make the first servo step a jump the controller refuses."""
    robot = sim.robot
    q_hold = np.array(robot.getTargetQ())  # the arm at rest, holding its target
    lagging = q_hold - np.array([0.0, 0.02, 0.0, 0.0, 0.0, 0.0])
    q = np.vstack([q_hold, q_hold, q_hold])
    real_actual = robot.getActualQ
    robot.getActualQ = lambda: lagging.tolist()
    try:
        stream_trajectory(robot, q, robot.dt, LIMITS, realtime=False)  # starts at the target: accepted
        with pytest.raises(CommandRejected, match=r"starts 0\.0200 rad"):
            stream_trajectory(robot, np.vstack([lagging] * 3), robot.dt, LIMITS, realtime=False)
    finally:
        robot.getActualQ = real_actual


def test_a_stream_handed_over_moving_is_continued_by_the_next(sim, arm, cell):
    """``hand_over`` ends a stream with the arm moving (no stop); the stream that continues it starts one period
    on (``start_velocity``); one that does not start there is rejected, and a real-time robot may not hand over."""
    from planning.grasp import plan_transfer
    from planning.segments import ruckig_brake
    from planning.trajectory import from_second_sample

    q0 = np.array(sim.robot.getActualQ())
    way = plan_transfer(q0, q0 + np.array([0.6, -0.3, 0.4, 0.0, 0.0, 0.0]), cell.limits, 0.002)
    k = len(way.q) // 2
    rep = stream_trajectory(sim.robot, way.q, 0.002, LIMITS, realtime=False, hand_over=lambda i: i == k)
    assert rep.handed_over_at == k and rep.ticks == len(way.q)
    np.testing.assert_allclose(sim.robot.getTargetQ(), way.q[k], atol=1e-12)
    brake = ruckig_brake(way.q[k], way.qd[k], way.qdd[k], cell.limits, 0.002)
    with pytest.raises(CommandRejected, match="starts"):  # planned from the moving state, sent from its first sample
        stream_trajectory(sim.robot, brake.q, 0.002, LIMITS, realtime=False, start_velocity=way.qd[k])
    stream_trajectory(sim.robot, from_second_sample(brake).q, 0.002, LIMITS, realtime=False,
                      start_velocity=way.qd[k])
    sim.robot.wait(0.3)
    assert np.max(np.abs(sim.robot.getActualQd())) < 1e-2
    with pytest.raises(CommandRejected, match="realtime False"):
        stream_trajectory(sim.robot, way.q, 0.002, LIMITS, realtime=True, hand_over=lambda i: False)
