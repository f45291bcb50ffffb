"""The real-time executor: streams a sampled joint trajectory through any robot with ur_rtde's ``servoJ``.

One sample per control period: ``initPeriod`` -> ``servoJ`` -> events of that tick -> ``waitPeriod``.
Everything is checked before the first command (finite, inside the position limits, every step within
the joint speed limit, the first sample at the robot's current position), so a bad trajectory is
rejected with nothing moved. On any fault the robot is stopped (``servoStop``) and the exception is
re-raised; a loop that falls behind by more than ``stall_periods`` periods is a stall: the arm is
stopped and ``DeadlineMissed`` raised. Units: rad, s.
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from drivers.interface import CommandRejected, DeadlineMissed, DriverError, ProtectiveStop


@dataclass(frozen=True)
class StreamLimits:
    """Position (rad) and speed (rad/s) limits the stream is checked against before it starts."""

    position_min: np.ndarray
    position_max: np.ndarray
    velocity: np.ndarray
    step_tolerance: float = 1.05  # a step may need up to this factor times the velocity limit
    start_tolerance: float = 2e-3  # rad: the first sample must be this close to the robot's target position


@dataclass
class StreamReport:
    """What happened. Times in seconds; jitter = |loop period - dt| measured on the wall clock."""

    ticks: int
    dt: float
    events: dict[str, int] = field(default_factory=dict)
    period_p50: float = 0.0
    period_p99: float = 0.0
    period_max: float = 0.0
    jitter_p50: float = 0.0
    jitter_p99: float = 0.0
    jitter_max: float = 0.0
    deadline_misses: int = 0
    wall_time: float = 0.0
    robot_time: float = 0.0
    handed_over_at: int | None = None  # the tick a hand_over ended the stream at, the arm moving


def check_stream(q: np.ndarray, dt: float, limits: StreamLimits, q_actual, start_velocity=None) -> np.ndarray:
    """Validate a stream; raise ``CommandRejected`` naming the tick, joint, value and limit.

    ``q_actual`` is where the stream must start: the robot's *target* joints (what its servo holds), which a
    servo stream continues from; the measured joints lag them by the tracking error (a loaded arm sags by
    up to ~0.01 rad, an arm pushing on an object by more). ``start_velocity`` (rad/s): a stream that continues
    one handed over while moving (``stream_trajectory``'s ``hand_over``) starts one period on from there,
    at ``q_actual + start_velocity * dt``."""
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != 6 or len(q) == 0:
        raise CommandRejected(f"trajectory must be N x 6 joint angles, got shape {q.shape}")
    if not (np.isfinite(dt) and dt > 0):
        raise CommandRejected(f"control period dt must be finite and > 0 s, got {dt!r}")
    bad = ~np.isfinite(q)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise CommandRejected(f"sample {k} joint {j} is {q[k, j]} (not finite)")
    lo, hi = np.asarray(limits.position_min), np.asarray(limits.position_max)
    bad = (q < lo) | (q > hi)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise CommandRejected(f"sample {k} joint {j} = {q[k, j]:.4f} rad is outside [{lo[j]:.4f}, {hi[j]:.4f}]")
    if len(q) > 1:
        speed = np.abs(np.diff(q, axis=0)) / dt
        cap = np.asarray(limits.velocity) * limits.step_tolerance
        bad = speed > cap
        if bad.any():
            k, j = np.argwhere(bad)[0]
            raise CommandRejected(f"step {k}->{k + 1} of joint {j} is {q[k + 1, j] - q[k, j]:.5f} rad in {dt} s "
                                  f"= {speed[k, j]:.3f} rad/s, beyond {cap[j]:.3f} rad/s")
    start = np.asarray(q_actual, dtype=float)
    if start_velocity is not None:
        start = start + np.asarray(start_velocity, dtype=float) * dt
    gap = np.abs(q[0] - start)
    if gap.max() > limits.start_tolerance:
        j = int(np.argmax(gap))
        raise CommandRejected(f"the trajectory starts {gap[j]:.4f} rad from the robot's joint {j} "
                              f"(tolerance {limits.start_tolerance} rad)")
    return q


def stream_trajectory(robot, q, dt: float, limits: StreamLimits,
                      events: Mapping[int, list[tuple[str, Callable[[], None]]]] | None = None,
                      lookahead_time: float = 0.03, gain: float = 1000.0, realtime: bool = True,
                      stall_periods: int = 5, clock: Callable[[], float] = _time.perf_counter,
                      after_tick: Callable[[int], None] | None = None,
                      hand_over: Callable[[int], bool] | None = None, start_velocity=None) -> StreamReport:
    """Stream ``q`` (N x 6, rad) at period ``dt`` through ``robot``; fire ``events[k]`` on tick k.

    ``events[k]`` are (name, callable) pairs called right after tick k's servoJ; ``after_tick(k)`` is
    called once the period of tick k has elapsed (e.g. to measure the state the tick produced).

    ``hand_over(k)``, asked after ``after_tick(k)``: True ends the stream there with the arm still moving, not
    stopped (``report.handed_over_at`` = k): the caller streams the motion that continues it, starting one period
    on (``start_velocity``: the velocity of q[k], rad/s), before the robot's next period; only a robot whose
    clock waits for its commands (a simulator, ``realtime`` False) can wait for that to be planned.

    ``realtime``: the robot keeps real time (ur_rtde, the emulator), so wall-clock periods are measured
    as deadlines; the simulator's ``waitPeriod`` runs faster than real time and is exempt.
    """
    if robot.isProtectiveStopped():
        raise ProtectiveStop("robot is in a protective stop; recover it before streaming")
    if hand_over is not None and realtime:
        raise CommandRejected("hand_over needs a robot whose clock waits for its commands (realtime False): a real "
                              "controller would stop the arm between the two streams")
    q = check_stream(q, dt, limits, robot.getTargetQ(), start_velocity)
    events = events or {}
    report = StreamReport(ticks=len(q), dt=dt)
    periods = []
    t_robot0 = robot.getTimestamp()
    w0 = w_prev = clock()
    try:
        for k in range(len(q)):
            t_start = robot.initPeriod()
            robot.servoJ(q[k].tolist(), 0.0, 0.0, dt, lookahead_time, gain)
            for name, fire in events.get(k, ()):
                fire()
                report.events[name] = k
            robot.waitPeriod(t_start)
            if after_tick is not None:
                after_tick(k)
            w = clock()
            period = w - w_prev
            w_prev = w
            if k > 0:
                periods.append(period)
                if realtime and period > 1.5 * dt:
                    report.deadline_misses += 1
                if realtime and period > stall_periods * dt:
                    raise DeadlineMissed(f"stream stalled: tick {k} came {period * 1000:.1f} ms after the previous "
                                         f"one ({stall_periods} periods of {dt * 1000:.1f} ms allowed)")
            if robot.isProtectiveStopped():
                raise ProtectiveStop(f"protective stop at tick {k} of {len(q)}")
            if hand_over is not None and k < len(q) - 1 and hand_over(k):
                report.handed_over_at = k
                break
    except (DriverError, KeyboardInterrupt):
        _stop(robot)
        raise
    if report.handed_over_at is None:
        _stop(robot)
    report.wall_time = clock() - w0
    report.robot_time = robot.getTimestamp() - t_robot0
    if periods:
        a = np.asarray(periods)
        jit = np.abs(a - dt)
        report.period_p50, report.period_p99, report.period_max = (float(np.median(a)), float(np.percentile(a, 99)),
                                                                   float(a.max()))
        report.jitter_p50, report.jitter_p99, report.jitter_max = (float(np.median(jit)),
                                                                   float(np.percentile(jit, 99)), float(jit.max()))
    return report


def _stop(robot) -> None:
    try:
        robot.servoStop(10.0)
    except DriverError:
        pass  # already stopped by the controller (protective stop): nothing more to do
