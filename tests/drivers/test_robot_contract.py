"""One contract for every robot driver, run against (a) the simulated robot used directly and (b) the real
ur_rtde driver (``drivers.ur.URRobot``, real ur_rtde 1.6.x) through the UR controller emulator subprocess.

The same calls must give the same results: moves reach their targets, a servoJ stream follows, speedJ and
the stops behave, bad values are refused before anything moves, and a protective stop makes commands fail
until ``recover()``. Time passes only through ``initPeriod``/``waitPeriod`` (simulated time in (a), real time
at 500 Hz in (b)), or inside blocking calls.
"""

from __future__ import annotations

import contextlib
import math
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers.interface import CommandRejected, ProtectiveStop, RobotControl, RobotReceive

HOME = [1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]  # configs/sim.toml [robot] home
DT = 0.002


@pytest.fixture(scope="module", params=["sim", "ursim"])
def backend(request):
    if request.param == "sim":
        from tossingbot.cell.sim_spec import build_sim_robot

        yield build_sim_robot()
        return
    from drivers.ur.robot import URRobot, URRobotConfig
    from drivers.ursim.process import emulator_process
    from tossingbot.cell.sim_spec import SIM_ROBOT_FACTORY

    with emulator_process(robot_factory=SIM_ROBOT_FACTORY) as host:
        robot = URRobot(URRobotConfig(host=host)).connect()
        try:
            yield robot
        finally:
            robot.disconnect()


@pytest.fixture
def robot(backend):
    """The backend at rest at HOME, out of any protective stop."""
    if backend.isProtectiveStopped():
        backend.recover()
    backend.moveJ(HOME, 1.05, 1.4)
    return backend


def periods(robot, n: int, each=None) -> None:
    """Let ``n`` control periods pass (calling ``each(k)`` at the start of period k)."""
    for k in range(n):
        t0 = robot.initPeriod()
        if each is not None:
            each(k)
        robot.waitPeriod(t0)


def until(robot, pred, n: int = 250) -> bool:
    """Let up to ``n`` control periods pass until ``pred()`` holds; what the robot reports arrives on another
    connection than the command, so a read-back needs a few periods, more on a loaded machine."""
    for _ in range(n):
        if pred():
            return True
        periods(robot, 1)
    return bool(pred())


def err(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))))


def test_connects_and_reports_a_running_robot_in_normal_mode(robot):
    assert isinstance(robot, RobotControl) and isinstance(robot, RobotReceive)
    assert robot.isConnected()
    assert robot.isProgramRunning()
    assert robot.getRobotMode() == 7
    assert robot.getSafetyMode() == 1
    assert not robot.isProtectiveStopped() and not robot.isEmergencyStopped()
    assert robot.getStepTime() == pytest.approx(DT)


def test_receive_fields_have_their_shapes_and_the_timestamp_rises(robot):
    for get in (robot.getActualQ, robot.getActualQd, robot.getTargetQ, robot.getActualTCPPose,
                robot.getActualTCPSpeed):
        v = get()
        assert len(v) == 6 and all(math.isfinite(x) for x in v), get.__name__
    assert err(robot.getActualQ(), HOME) < 1e-3
    t0, w0 = robot.getTimestamp(), time.monotonic()
    periods(robot, 10)
    assert until(robot, lambda: robot.getTimestamp() >= t0 + 0.01 - 1e-9)
    t1, w1 = robot.getTimestamp(), time.monotonic()
    assert t1 - t0 < (w1 - w0) + 0.3  # seconds, not ms or ticks (0.3 s: the emulator's catch-up after a stall)


def test_tcp_pose_matches_the_kinematic_model_at_rest(robot, arm):
    from planning.kinematics import fk

    q1 = [h + d for h, d in zip(HOME, (0.3, -0.2, 0.25, 0.2, -0.3, 0.5), strict=True)]
    robot.moveJ(q1, 1.05, 1.4)
    pose, q = np.array(robot.getActualTCPPose()), np.array(robot.getActualQ())
    T = fk(arm, q)
    assert np.linalg.norm(pose[:3] - T[:3, 3]) < 1e-3
    assert np.allclose(Rotation.from_rotvec(pose[3:]).as_matrix(), T[:3, :3], atol=2e-3)
    assert np.linalg.norm(robot.getActualTCPSpeed()) < 1e-2


def test_moveJ_reaches_its_target_within_a_milliradian(robot):
    q1 = [h + d for h, d in zip(HOME, (0.25, -0.15, 0.2, 0.1, -0.2, 0.3), strict=True)]
    robot.moveJ(q1, 1.05, 1.4)
    assert err(robot.getActualQ(), q1) < 1e-3
    # the receive connection may still hold the period before the move's last one
    assert until(robot, lambda: err(robot.getTargetQ(), q1) < 1e-6)


def test_asynchronous_moveJ_returns_at_once_reports_progress_and_arrives(robot):
    q1 = [h + d for h, d in zip(HOME, (-0.3, 0.0, 0.0, 0.0, 0.0, -0.3), strict=True)]
    robot.moveJ(q1, 1.0, 2.0, True)
    assert robot.getAsyncOperationProgress() >= 0
    assert err(robot.getActualQ(), HOME) < 0.05  # it has only just started
    n = 0
    while robot.getAsyncOperationProgress() >= 0 and n < 1500:
        periods(robot, 1)
        n += 1
    assert 100 < n < 1500  # ~0.8 s of motion
    periods(robot, 100)  # settle
    assert err(robot.getActualQ(), q1) < 1e-3


def test_servoJ_streams_250_periods_with_initPeriod_and_waitPeriod(robot):
    q0 = np.array(robot.getActualQ())
    amp = np.array([0.15, 0.0, 0.0, 0.0, -0.15, 0.1])
    n = 250
    commanded, actual = [], []

    def target(k: int) -> np.ndarray:
        s = min(k + 1, n) / n
        return q0 + amp * (1 - np.cos(np.pi * s)) / 2  # rest to rest, peak 0.47 rad/s

    def step(k: int) -> None:
        q = target(k)
        robot.servoJ(q.tolist(), 0.5, 0.5, DT, 0.1, 300)
        commanded.append(q)
        actual.append(robot.getActualQ())

    periods(robot, n, step)
    periods(robot, 50, lambda k: robot.servoJ(target(n).tolist(), 0.5, 0.5, DT, 0.1, 300))  # hold the end
    robot.servoStop(10.0)
    periods(robot, 20)
    assert len(commanded) == n
    lag = max(err(a, c) for a, c in zip(actual, commanded, strict=True))
    assert lag < 0.03  # a few periods of transport delay at <0.5 rad/s
    assert err(robot.getActualQ(), q0 + amp) < 2e-3
    assert not robot.isProtectiveStopped()


def test_speedJ_reaches_the_commanded_velocity_then_speedStop_halts(robot):
    qd = [0.2, 0.0, 0.0, 0.0, 0.0, -0.3]
    robot.speedJ(qd, 1.5, 0.0)
    periods(robot, 150)  # 0.3 s: the 0.2 s ramp is over
    assert err(robot.getActualQd(), qd) < 0.03
    robot.speedStop(5.0)
    periods(robot, 50)
    assert np.max(np.abs(robot.getActualQd())) < 1e-2
    q = robot.getActualQ()
    periods(robot, 25)
    assert err(robot.getActualQ(), q) < 1e-3  # it stays


def test_stopJ_halts_an_asynchronous_move_short_of_its_target(robot):
    q1 = [HOME[0] + 1.0, *HOME[1:]]
    robot.moveJ(q1, 1.0, 2.0, True)
    periods(robot, 150)
    robot.stopJ(4.0)
    periods(robot, 10)
    assert np.max(np.abs(robot.getActualQd())) < 1e-2
    q = robot.getActualQ()
    assert abs(q[0] - q1[0]) > 0.3
    periods(robot, 50)
    assert err(robot.getActualQ(), q) < 1e-3  # the move was cancelled, not paused


def test_bad_values_are_rejected_before_anything_moves(robot):
    for _ in range(250):  # let whatever the previous test left in motion settle first
        if max(abs(v) for v in robot.getActualQd()) < 1e-4:
            break
        periods(robot, 2)
    q = robot.getActualQ()
    nan, inf = float("nan"), float("inf")
    bad = [
        lambda: robot.moveJ([nan] * 6),
        lambda: robot.moveJ(q[:5]),
        lambda: robot.moveJ(q, 4.0, 1.4),  # beyond 3.14 rad/s
        lambda: robot.moveJ(q, 1.0, 50.0),  # beyond 40 rad/s^2
        lambda: robot.moveL([0.1, 0.2, inf, 0, 0, 0]),
        lambda: robot.speedJ([4.0, 0, 0, 0, 0, 0], 1.0),
        lambda: robot.servoJ([*q[:5], nan], 0.5, 0.5, DT, 0.1, 300),
        lambda: robot.servoJ(q, 0.5, 0.5, DT, 0.5, 300),  # lookahead beyond 0.2 s
        lambda: robot.servoJ(q, 0.5, 0.5, DT, 0.1, 50),  # gain below 100
    ]
    for i, cmd in enumerate(bad):
        with pytest.raises(CommandRejected):
            cmd()
        assert robot.isProgramRunning(), f"command {i} stopped the program"
    periods(robot, 20)
    assert err(robot.getActualQ(), q) < 1e-4
    assert not robot.isProtectiveStopped()


def test_digital_outputs_read_back(robot):
    robot.setStandardDigitalOut(2, True)
    robot.setToolDigitalOut(1, True)
    assert until(robot, lambda: robot.getDigitalOutState(2) and robot.getToolDigitalOutState(1))
    assert not robot.getDigitalOutState(3) and not robot.getToolDigitalOutState(0)
    robot.setStandardDigitalOut(2, False)
    robot.setToolDigitalOut(1, False)
    assert until(robot, lambda: not robot.getDigitalOutState(2) and not robot.getToolDigitalOutState(1))


def _commands_fail_until_recovered(robot) -> None:
    assert robot.isProtectiveStopped()
    assert robot.getSafetyMode() == 3
    for cmd in (lambda: robot.moveJ(HOME), lambda: robot.servoJ(HOME, 0.5, 0.5, DT, 0.1, 300),
                lambda: robot.speedJ([0.1, 0, 0, 0, 0, 0], 1.0), lambda: robot.moveL(robot.getActualTCPPose())):
        with pytest.raises(ProtectiveStop):
            cmd()
    with pytest.raises(CommandRejected):  # the controller refuses during the first 5 s
        robot.unlockProtectiveStop()
    assert robot.isProtectiveStopped()
    robot.stopJ(2.0)  # stopping a stopped robot is fine
    robot.recover()
    assert not robot.isProtectiveStopped()
    assert robot.getSafetyMode() == 1
    assert robot.isProgramRunning()
    q1 = [HOME[0] + 0.1, *HOME[1:]]
    robot.moveJ(q1)
    assert err(robot.getActualQ(), q1) < 1e-3


def test_a_joint_target_beyond_the_limits_is_a_protective_stop_until_recovery(robot):
    q = robot.getActualQ()
    beyond = [HOME[0] + 5.0, *HOME[1:]]  # joint 0 at 6.57 rad, beyond its 2 pi limit
    with pytest.raises(ProtectiveStop):
        robot.moveJ(beyond)
    assert err(robot.getActualQ(), q) < 1e-3  # refused before moving
    _commands_fail_until_recovered(robot)


def test_a_huge_servoJ_step_is_a_protective_stop_until_recovery(robot):
    step = [HOME[0] + 0.5, *HOME[1:]]  # 0.5 rad in one 2 ms period: 250 rad/s
    # servoJ does not wait for the controller (ur_rtde returns at once): the stop shows within periods
    with contextlib.suppress(ProtectiveStop):
        robot.servoJ(step, 0.5, 0.5, DT, 0.1, 300)
    deadline = time.monotonic() + 2.0
    while not robot.isProtectiveStopped() and time.monotonic() < deadline:
        periods(robot, 1)
    assert robot.isProtectiveStopped()
    assert err(robot.getActualQ(), HOME) < 1e-2
    _commands_fail_until_recovered(robot)


def test_moveL_follows_a_straight_line_to_the_pose(robot):
    # last of the contract: a moveL gone wrong can leave the arm against the scene, where no recovery helps
    start = np.array(robot.getActualTCPPose())
    target = start + np.array([0.05, 0.03, -0.04, 0.0, 0.0, 0.0])
    robot.moveL(target.tolist(), 0.2, 1.0, True)
    path = []
    n = 0
    while robot.getAsyncOperationProgress() >= 0 and n < 2000:
        periods(robot, 1)
        path.append(robot.getActualTCPPose()[:3])
        n += 1
    periods(robot, 100)
    end = np.array(robot.getActualTCPPose())
    assert np.linalg.norm(end[:3] - target[:3]) < 1e-3
    assert np.allclose(Rotation.from_rotvec(end[3:]).as_matrix(), Rotation.from_rotvec(target[3:]).as_matrix(),
                       atol=5e-3)
    d = (target[:3] - start[:3]) / np.linalg.norm(target[:3] - start[:3])
    off_line = [np.linalg.norm((p - start[:3]) - np.dot(p - start[:3], d) * d) for p in np.array(path)]
    assert max(off_line) < 3e-3


# ---------------------------------------------------------------------------------------------------- URRobot


def test_urrobot_config_names_the_bad_value_and_its_limit():
    from drivers.ur.robot import URRobotConfig

    URRobotConfig(host="192.168.1.10")
    for kwargs, text in (({"host": ""}, "host"), ({"lookahead_time": 0.5}, r"\[0.03, 0.2\]"),
                         ({"gain": 50}, r"\[100, 2000\]"), ({"frequency": 1000}, "500"),
                         ({"max_joint_speed": 4.0}, "3.14"), ({"max_joint_acceleration": 0}, "40"),
                         ({"clear_settle": float("nan")}, r"clear_settle.*\[0, 1\] s")):
        with pytest.raises(ValueError, match=text):
            URRobotConfig(**{"host": "192.168.1.10", **kwargs})


def test_urrobot_commands_before_connect_raise_not_connected():
    from drivers.interface import NotConnected
    from drivers.ur.robot import URRobot

    robot = URRobot("127.0.0.1")
    assert not robot.isConnected()
    with pytest.raises(NotConnected, match="connect"):
        robot.moveJ(HOME)
    with pytest.raises(CommandRejected):  # values are checked before anything else
        robot.moveJ([float("nan")] * 6)
