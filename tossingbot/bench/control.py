"""``tossingbot bench control``: the servo loop against a robot and the simulator's speed.

- Servo loop: ``N`` periods of servoJ streamed with initPeriod/waitPeriod at the robot's period, as
  ``drivers.streaming`` does; wall-clock period p50/p99/max, jitter |period - dt| and deadline misses
  (periods longer than 1.5 dt). Against the UR controller emulator (the real ur_rtde library on
  loopback) when ``--emulator`` is given, which is the real-time path.
- Simulator: the real-time factor (simulated seconds per wall second) of the PyBullet cell with 12
  objects resting in the bin and the arm holding, and with the arm servoing a sinusoid.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from drivers.streaming import StreamLimits, stream_trajectory
from tossingbot.bench import check_count
from tossingbot.cell.config import Cell, load_cell
from tossingbot.cell.sim_spec import build_sim_cell


def sine_stream(q0: np.ndarray, n: int, dt: float, amplitude: float = 0.2, period: float = 2.0) -> np.ndarray:
    """n samples of a smooth joint sinusoid about q0 (rad), starting at q0."""
    t = np.arange(n)[:, None] * dt
    return q0 + amplitude * (1 - np.cos(2 * np.pi * t / period)) / 2 * np.array([1, -1, 1, -1, 1, -1])


BENCH_STALL_PERIODS = 50  # the bench measures late periods instead of aborting on the first 10 ms one


def servo_loop(robot, cell: Cell, n: int, realtime: bool) -> dict:
    q0 = np.array(robot.getActualQ())
    q = sine_stream(q0, n, cell.dt)
    lim = cell.limits
    rep = stream_trajectory(robot, q, cell.dt, StreamLimits(lim.position_min, lim.position_max, lim.velocity),
                            realtime=realtime, stall_periods=BENCH_STALL_PERIODS)
    return {"periods": rep.ticks, "dt_s": rep.dt, "period_p50_s": rep.period_p50, "period_p99_s": rep.period_p99,
            "period_max_s": rep.period_max, "jitter_p50_s": rep.jitter_p50, "jitter_p99_s": rep.jitter_p99,
            "jitter_max_s": rep.jitter_max, "deadline_misses": rep.deadline_misses, "wall_s": rep.wall_time,
            "robot_s": rep.robot_time}


def sim_rtf(cell: Cell, seconds: float = 5.0, n_objects: int = 12) -> dict:
    sim = build_sim_cell(cell.path, seed=0)
    try:
        sim.drop_objects(["seen"], n_objects)
        t0 = time.perf_counter()
        sim.robot.wait(seconds)
        hold = seconds / (time.perf_counter() - t0)
        n = int(seconds / cell.dt)
        t0 = time.perf_counter()
        servo_loop(sim.robot, cell, n, realtime=False)
        servo = seconds / (time.perf_counter() - t0)
    finally:
        sim.close()
    return {"objects": n_objects, "sim_seconds": seconds, "rtf_holding": hold, "rtf_servoing": servo}


def bench_control(cell: Cell, periods: int = 2500, emulator_host: str | None = None) -> dict:
    check_count("--periods", periods)
    out = {"bench": "control", "cell": str(cell.path),
           "machine": {"platform": platform.platform(), "python": platform.python_version()}}
    out["simulator"] = sim_rtf(cell)
    if emulator_host:
        from drivers.ur.robot import URRobot, URRobotConfig

        robot = URRobot(URRobotConfig(host=emulator_host))
        robot.connect()
        try:
            out["emulator"] = servo_loop(robot, cell, periods, realtime=True)
        finally:
            robot.disconnect()
    return out


def print_report(rep: dict) -> None:
    s = rep["simulator"]
    print(f"bench control: simulator with {s['objects']} objects, {s['sim_seconds']:.0f} s simulated")
    print(f"  real-time factor: {s['rtf_holding']:.2f}x holding, {s['rtf_servoing']:.2f}x servoing (500 Hz)")
    if "emulator" in rep:
        e = rep["emulator"]
        print(f"  servo loop through ur_rtde + emulator, {e['periods']} periods at {1 / e['dt_s']:.0f} Hz:")
        print(f"    period p50 {e['period_p50_s'] * 1e3:.3f} ms, p99 {e['period_p99_s'] * 1e3:.3f} ms, "
              f"max {e['period_max_s'] * 1e3:.3f} ms")
        print(f"    jitter p50 {e['jitter_p50_s'] * 1e6:.0f} us, p99 {e['jitter_p99_s'] * 1e6:.0f} us, "
              f"max {e['jitter_max_s'] * 1e6:.0f} us; deadline misses (> 1.5 dt) {e['deadline_misses']}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--periods", type=int, default=2500, help="servo periods streamed (default 2500 = 5 s)")
    p.add_argument("--emulator", action="store_true", help="also run the loop through ur_rtde + the emulator")
    p.add_argument("--host", default=None, help="loopback address for the emulator (default: a free 127.0.0.x)")


def run_from_args(args: argparse.Namespace) -> dict:
    cell = load_cell(args.cell)
    if not args.emulator:
        return bench_control(cell, periods=args.periods)
    from drivers.ursim.process import emulator_process
    from tossingbot.cell.sim_spec import SIM_ROBOT_FACTORY

    with emulator_process(args.host, extra_args=["--cell", args.cell], robot_factory=SIM_ROBOT_FACTORY) as host:
        return bench_control(cell, periods=args.periods, emulator_host=host)
