"""The tools: ``plan-throw``, ``throw``, ``ursim``, ``record-heightmap-stats`` and ``export-weights``."""

from __future__ import annotations

import argparse

import numpy as np

from tossingbot.cell.config import DEFAULT_CELL, load_cell
from tossingbot.cli.options import write_json


def cmd_plan_throw(args: argparse.Namespace) -> int:
    from tossingbot.cell.arm import cell_arm, plan_cell_throw, throw_plan_json

    cell = load_cell(args.cell)
    if (args.target is None) == (args.box is None):
        raise SystemExit("plan-throw: give exactly one of --target X Y Z or --box K")
    if args.box is not None:
        if not 0 <= args.box < len(cell.boxes.targets):
            raise SystemExit(f"plan-throw: --box {args.box} is outside 0..{len(cell.boxes.targets) - 1}")
        target = cell.boxes.targets[args.box]
    else:
        target = np.array(args.target, dtype=float)
    arm = cell_arm(cell)
    plan = plan_cell_throw(cell, target, start_q=args.start, backend=args.backend, arm=arm,
                           release_latency=args.release_latency)
    data = throw_plan_json(plan, cell, arm, target)
    tr = plan.trajectory
    k = tr.events["release"]
    print(f"throw to {np.round(target, 4).tolist()} m ({args.backend}): release at t = {k * tr.dt:.3f} s "
          f"(tick {k}), stop at t = {tr.duration:.3f} s")
    print(f"  release position {np.round(plan.release.position, 4).tolist()} m, velocity "
          f"{np.round(plan.release.velocity, 4).tolist()} m/s, |v| = {plan.release.speed:.3f} m/s")
    print(f"  max feasible release speed {plan.max_speed:.3f} m/s: margin {plan.speed_margin:.1%}")
    print("  peak use of limits: " + ", ".join(f"{q} {v:.0%}" for q, v in tr.peak_fraction(cell.limits).items()))
    write_json(args.json, data)
    return 0


def cmd_throw(args: argparse.Namespace) -> int:
    from tossingbot.bench.single_throw import run_single_throw

    cell = load_cell(args.cell)
    res = run_single_throw(cell, args.object, args.box, seed=args.seed, backend=args.backend,
                           drag_coefficient=args.drag)
    d = res.to_dict()
    print(f"throw {args.object} -> box {args.box} (seed {args.seed}): grasped {res.grasped}, "
          f"landed in box {res.landed_box}: {'SUCCESS' if res.success else 'MISS'}")
    if res.landing_point is not None:
        print(f"  landing point {np.round(res.landing_point, 4).tolist()} m, target "
              f"{np.round(res.target, 4).tolist()} m, horizontal error {res.landing_error * 100:.1f} cm")
    if res.measured_release_position is not None:
        print(f"  release position commanded {np.round(res.commanded_release_position, 4).tolist()} m, measured "
              f"{np.round(res.measured_release_position, 4).tolist()} m "
              f"(error {res.release_position_error * 1e3:.2f} mm)")
        print(f"  release velocity commanded {np.round(res.commanded_release_velocity, 4).tolist()} m/s, measured "
              f"{np.round(res.measured_release_velocity, 4).tolist()} m/s (error {res.release_velocity_error:.2%})")
    if res.object_release_delay is not None:
        print(f"  the object left the fingers {res.object_release_delay * 1e3:+.0f} ms from the release tick")
    if res.protective_stop:
        print(f"  protective stop: {res.protective_stop}")
    write_json(args.json, d)
    return 0


def cmd_ursim(args: argparse.Namespace) -> int:
    from drivers.ursim import serve
    from drivers.ursim.sim_service import DEFAULT_SIM_PORT
    from tossingbot.cell.sim_spec import build_sim_robot

    robot = build_sim_robot(args.cell, seed=args.seed)
    print(f"UR controller emulator on {args.host} (RTDE 30004, dashboard 29999, script 30003; sim service "
          f"{DEFAULT_SIM_PORT}: camera frames, bin refills); Ctrl-C to stop", flush=True)
    try:
        serve(robot, args.host, sim_port=DEFAULT_SIM_PORT)
    except KeyboardInterrupt:
        pass
    return 0


def cmd_record_heightmap_stats(args: argparse.Namespace) -> int:
    from tossingbot.bench.heightmap_stats import record_sim_heightmap_stats

    stats = record_sim_heightmap_stats(args.cell, n=args.n, seed=args.seed, objects=tuple(args.objects))
    path = stats.save(args.json)
    print(f"heightmap statistics from {args.n} simulated bins: colour mean {np.round(stats.color_mean, 4).tolist()}, "
          f"std {np.round(stats.color_std, 4).tolist()}; height mean {stats.height_mean:.4f} m, "
          f"std {stats.height_std:.4f} m")
    print(f"wrote {path}")
    return 0


def cmd_export_weights(args: argparse.Namespace) -> int:
    from tossingbot.learning.pretrained import export_weights

    info = export_weights(args.checkpoint, args.out)
    print(f"wrote {info['path']} ({info['bytes'] / 1e6:.1f} MB): width {info['width']}, {info['run_steps']} steps, "
          f"{info['train_steps']} training updates, method {info['settings'].get('method')}")
    write_json(args.json, info)
    return 0


def add_tool_commands(sub) -> None:
    p = sub.add_parser("plan-throw", help="plan a throw to a target and write the trajectory as JSON",
                       description="Plan the curl/uncurl throw primitive from a post-grasp state to the "
                                   "ballistic release for a target, then a brake to rest.")
    p.add_argument("--target", nargs=3, type=float, metavar=("X", "Y", "Z"), help="landing point (m, base frame)")
    p.add_argument("--box", type=int, metavar="K", help="use box K's target from the cell instead of --target")
    p.add_argument("--from", dest="start", nargs=6, type=float, metavar="Q",
                   help="start joint angles (rad); default: the cell's post-grasp state over the workspace centre")
    p.add_argument("--backend", choices=("ruckig", "toppra"), default="ruckig")
    p.add_argument("--release-latency", type=float, default=None, metavar="S",
                   help="gripper opening latency (s); default: the gripper's")
    p.add_argument("--cell", default=str(DEFAULT_CELL), help="cell TOML file (default: configs/sim.toml)")
    p.add_argument("--json", metavar="PATH", help="write the planned throw here")
    p.set_defaults(func=cmd_plan_throw)

    p = sub.add_parser("throw", help="simulator: grasp one isolated object at its centre of mass and throw it to a box",
                       description="One scripted pick and physics-only throw in the simulated cell; prints the "
                                   "landing point, whether it landed in the box, and the measured release state "
                                   "beside the commanded one.")
    p.add_argument("--object", default="ball", help="object name (ball, cube, rod, hammer, screwdriver, dumbbell, "
                                                     "bracket, disc) or a URDF path")
    p.add_argument("--box", type=int, default=0, metavar="K", help="target box index")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--backend", choices=("ruckig", "toppra"), default="ruckig")
    p.add_argument("--drag", type=float, default=0.0, metavar="CD", help="aerodynamic drag coefficient (0 = off)")
    p.add_argument("--cell", default=str(DEFAULT_CELL))
    p.add_argument("--json", metavar="PATH")
    p.set_defaults(func=cmd_throw)

    p = sub.add_parser("ursim", help="run the UR controller emulator backed by the simulated robot (foreground)",
                       description="Serve RTDE (30004), dashboard (29999) and script (30003) on HOST so the real "
                                   "ur_rtde library can drive the simulated UR5. Ctrl-C to stop.")
    p.add_argument("--host", default="127.0.0.2", help="loopback address to listen on (default 127.0.0.2)")
    p.add_argument("--cell", default=str(DEFAULT_CELL))
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_ursim)

    p = sub.add_parser("record-heightmap-stats", help="heightmap normalisation statistics from simulated bins",
                       description="Drop 12 random objects into the simulated bin N times, build the side camera's "
                                   "heightmaps and record their per-channel mean and std (Sec. III-A).")
    p.add_argument("--n", type=int, default=100, help="number of images (default 100, as in the paper)")
    p.add_argument("--objects", nargs="+", default=["seen"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cell", default=str(DEFAULT_CELL))
    p.add_argument("--json", required=True, metavar="PATH", help="where to write the statistics")
    p.set_defaults(func=cmd_record_heightmap_stats)

    p = sub.add_parser("export-weights", help="strip a run's checkpoint to the weights that ship (no optimiser state)",
                       description="Keep the weights, model config, steps and settings of a run's checkpoint.pt; "
                                   "tossingbot/learning/checkpoints/<method>-seen.pt is what run and eval load "
                                   "by default.")
    p.add_argument("checkpoint", help="a run's checkpoint.pt")
    p.add_argument("--out", required=True, help="where to write the weights")
    p.add_argument("--json", metavar="PATH")
    p.set_defaults(func=cmd_export_weights)
