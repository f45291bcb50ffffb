"""The emulated controller's loop against a simulated arm, one period at a time (no sockets): its jitter buffer
keeps a servo stream step for step when the loop falls behind, digital outputs stay in their place among the
servo targets, and the protective-stop unlock is judged on the controller's own clock."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from drivers.ursim import variables as V
from drivers.ursim.control_script import Cmd, ControlScript
from drivers.ursim.controller import Controller, EmulatorConfig
from tossingbot.cell.sim_spec import build_sim_robot

SPEED = 2.5  # rad/s of joint 0: within its 3.14 rad/s limit, two steps in one period are not


@pytest.fixture(scope="module")
def robot():
    return build_sim_robot()


def _controller(robot, **config) -> Controller:
    robot.recover()
    c = Controller(robot, EmulatorConfig(**config))
    c.program = ControlScript(robot, c.regs, c.period)
    c.runtime_state = V.RUNTIME_PLAYING
    c.step()  # the script's first period: ready for commands
    return c


def _servo_package(q) -> dict[str, object]:
    """What ur_rtde's servoJ writes: the command id and q, speed, acceleration, time, lookahead, gain."""
    args = [*map(float, q), 0.0, 0.0, 0.002, 0.1, 300.0]
    return {"input_int_register_0": int(Cmd.SERVOJ), **{f"input_double_register_{i}": v for i, v in enumerate(args)}}


def _queue_stream(c: Controller, robot, n: int, release_at: int | None = None) -> np.ndarray:
    """``n`` servo targets moving joint 0 at ``SPEED``, queued at once (a loop that stalled while a client streamed
    them); with ``release_at``, tool output 0 is set high in a package right after that target."""
    q0 = np.array(robot.getTargetQ())
    targets = np.repeat(q0[None], n, axis=0)
    targets[:, 0] += SPEED * c.period * np.arange(1, n + 1)
    for k, q in enumerate(targets):
        c.write_inputs(_servo_package(q))
        if k == release_at:
            c.write_inputs({"tool_digital_output_mask": 1, "tool_digital_output": 1})
    return targets


def test_a_stalled_stream_is_applied_step_for_step_with_its_output_in_place(robot):
    robot.setToolDigitalOut(0, False)
    c = _controller(robot)
    targets = _queue_stream(c, robot, 300, release_at=150)  # 0.6 s of targets behind: a long stall
    assert c.behind_clients
    seen, output_on = [], None
    for k in range(300):
        c.step()
        seen.append(robot.getTargetQ()[0])
        if output_on is None and robot.getToolDigitalOutState(0):
            output_on = k
    assert not robot.isProtectiveStopped(), robot.protective_stop_reason
    assert not c.behind_clients and c.stats.merged_servo_targets == 0
    assert c.stats.max_servo_backlog == 300  # 299 targets and the output, after the first period
    np.testing.assert_allclose(np.diff(seen), SPEED * c.period, atol=1e-9)  # one streamed step per period
    np.testing.assert_allclose(seen[-1], targets[-1, 0], atol=1e-9)
    assert output_on == 150, "the output must be set in the period of the target it followed"


def test_a_backlog_beyond_max_servo_lag_is_merged_and_says_the_host_is_too_slow(robot, caplog):
    c = _controller(robot, max_servo_lag=0.1)  # 50 targets
    _queue_stream(c, robot, 300)
    with caplog.at_level(logging.WARNING, logger="drivers.ursim"):
        for _ in range(10):
            c.step()
    assert c.stats.merged_servo_targets > 0
    assert robot.isProtectiveStopped()  # 250 steps applied as one: far beyond the joint speed limit
    assert "behind the servo stream" in caplog.text and "max_servo_lag 0.1 s" in caplog.text


def test_the_unlock_waits_five_seconds_of_the_controllers_clock(robot):
    c = _controller(robot)
    robot.triggerProtectiveStop()
    c.step()
    assert c.protective_stopped
    t_stop = robot.getTimestamp()
    while robot.getTimestamp() - t_stop < 4.9:
        c.step()
    ok, why = c.unlock_protective_stop()
    assert not ok and why.startswith("4.9"), why
    while robot.getTimestamp() - t_stop < 5.0 - 1e-9:
        c.step()
    assert c.unlock_protective_stop() == (True, "unlocked")  # at 5 s of the controller's clock, whatever the wall
    assert not robot.isProtectiveStopped()


def test_emulator_config_names_a_bad_servo_lag():
    with pytest.raises(ValueError, match=r"max_servo_lag must be > 0 s, got 0"):
        EmulatorConfig(max_servo_lag=0)
