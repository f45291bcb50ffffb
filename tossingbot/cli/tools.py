"""The tools: ``plan-throw``, ``throw``, ``ursim``, ``record-heightmap-stats``, ``export-weights``,
``average-weights``, ``check-cell`` and ``make-cell``."""

from __future__ import annotations

import argparse

import numpy as np

from tossingbot.cell.config import DEFAULT_CELL, load_cell
from tossingbot.cli.options import percent, positive_int, seed_int, write_json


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
                           drag_coefficient=args.drag, offset=args.offset, residual=args.residual)
    d = res.to_dict()
    print(f"throw {args.object} -> box {args.box} (seed {args.seed}): grasped {res.grasped}, "
          f"landed in box {res.landed_box}: {'SUCCESS' if res.success else 'MISS'}")
    if res.residual:
        print(f"  horizontal release speed {res.release_speed_xy:.4f} m/s (ballistic "
              f"{res.release_speed_xy - res.residual:.4f} {res.residual:+.4f} residual)")
    if res.landing_point is not None:
        print(f"  landing point {np.round(res.landing_point, 4).tolist()} m, target "
              f"{np.round(res.target, 4).tolist()} m, horizontal error {res.landing_error * 100:.1f} cm")
    if res.measured_release_position is not None:
        print(f"  release position commanded {np.round(res.commanded_release_position, 4).tolist()} m, measured "
              f"{np.round(res.measured_release_position, 4).tolist()} m "
              f"(error {res.release_position_error * 1e3:.2f} mm)")
        print(f"  release velocity commanded {np.round(res.commanded_release_velocity, 4).tolist()} m/s, measured "
              f"{np.round(res.measured_release_velocity, 4).tolist()} m/s (error {res.release_velocity_error:.2%})")
    if res.in_hand_turn is not None:
        print(f"  it turned {res.in_hand_turn:.1f} deg in the fingers from the grasp to the open command"
              + (" and slipped out of them before it" if res.lost_before_open else ""))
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

    _check_loopback(args.host)
    robot = build_sim_robot(args.cell, seed=args.seed)
    print(f"UR controller emulator on {args.host} (RTDE 30004, dashboard 29999, script 30003; sim service "
          f"{DEFAULT_SIM_PORT}: camera frames, bin refills); Ctrl-C to stop", flush=True)
    try:
        serve(robot, args.host, sim_port=DEFAULT_SIM_PORT)
    except KeyboardInterrupt:
        pass
    except OSError as e:  # the address is not this machine's, or a port is taken
        raise ValueError(str(e)) from None
    return 0


def _check_loopback(host: str) -> None:
    """Refuse (``ValueError``) an address that is not a loopback one: the emulator takes URScript from anyone who
    connects, so ``tossingbot ursim`` serves this machine only (``python -m drivers.ursim --host`` for others)."""
    import ipaddress
    import socket

    try:
        address = ipaddress.ip_address(socket.gethostbyname(host))
    except (OSError, ValueError):
        raise ValueError(f"--host {host!r} is not an address this machine can listen on") from None
    if not address.is_loopback:
        raise ValueError(f"--host {host} ({address}) is not a loopback address (127.0.0.0/8): the emulator runs any "
                         f"URScript sent to it, so `tossingbot ursim` serves this machine only; `python -m "
                         f"drivers.ursim --host {host} --robot-factory ...` serves another interface on purpose")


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

    info = export_weights(args.checkpoint, args.out, with_optimizer=args.with_optimizer)
    print(f"wrote {info['path']} ({info['bytes'] / 1e6:.1f} MB): width {info['width']}, {info['run_steps']} steps, "
          f"{info['train_steps']} training updates, method {info['settings'].get('method')}"
          + (", with the optimiser's state" if info["optimizer"] else ""))
    write_json(args.json, info)
    return 0


def cmd_average_weights(args: argparse.Namespace) -> int:
    from tossingbot.learning.pretrained import average_weights

    info = average_weights(args.checkpoints, args.out)
    steps = ", ".join(f"{a['run_steps']}" for a in info["averaged_from"])
    print(f"wrote {info['path']} ({info['bytes'] / 1e6:.1f} MB): the mean of {len(info['averaged_from'])} snapshots "
          f"at {steps} steps, width {info['width']}, method {info['settings'].get('method')}")
    write_json(args.json, info)
    return 0


def _cm(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def print_cell_report(rep: dict) -> None:
    """The ``check-cell`` table of a ``tossingbot.cell.validation.CellReport`` (as a dict)."""
    vmax = rep["max_release_speed"]
    print(f"cell {rep['cell']}: {rep['n_boxes']} box{'es' if rep['n_boxes'] != 1 else ''}; the release configuration "
          f"reaches {'-' if vmax is None else f'{vmax:.3f}'} m/s")
    print(f"  {'box':>3s} {'dist m':>6s} {'d m':>5s} {'v_hat':>5s} {'|v|':>5s} {'margin%':>7s} {'throw cm':>8s} "
          f"{'box cm':>10s} {'bin cm':>6s} {'edge cm':>7s}  {'overhead u px':>13s} {'v px':>9s} {'px^2':>5s} "
          f"{'edge px':>7s} {'floor%':>6s} {'depth m':>7s}")
    for r in rep["boxes"]:
        o = r.get("overhead") or {}
        near = "-" if r.get("nearest_box") is None else f"{_cm(r['gap_to_nearest_box'])} ({r['nearest_box']})"
        uv = (f"{o['u'][0]:5.0f}..{o['u'][1]:<5.0f} {o['v'][0]:4.0f}..{o['v'][1]:<4.0f} {o['footprint_px']:5.0f} "
              f"{o['pixel_margin']:7.0f} {percent(o.get('floor_visible')):>6s} {o['floor_depth']:7.3f}") if o else "-"
        no_speed = f"{'-':>5s} {'-':>5s} {'-':>5s} {'-':>7s}"
        speed = (f"{r['throw_distance']:5.3f} {r['v_hat_xy']:5.3f} {r['release_speed']:5.3f} "
                 f"{percent(r['speed_margin']):>7s}") if "speed_margin" in r else no_speed
        print(f"  {r['index']:3d} {r['distance']:6.3f} {speed} {_cm(r.get('throw_clearance')):>8s} {near:>10s} "
              f"{_cm(r.get('gap_to_bin')):>6s} {_cm(r.get('gap_to_table_edge')):>7s}  {uv}")
    side = rep.get("side")
    if side and "pixel_margin" in side:
        print(f"  side camera: the workspace floor within the {side['grasp_reach']:.3f} m top-down reach spans u "
              f"{side['u'][0]:.0f}..{side['u'][1]:.0f}, v {side['v'][0]:.0f}..{side['v'][1]:.0f} px (margin "
              f"{side['pixel_margin']:.0f} px), depth {side['depth'][0]:.2f}..{side['depth'][1]:.2f} m; "
              f"{percent(side['workspace_in_view'])} % of the whole floor in view"
              + (f"; {percent(side['floor_visible'])} % of it past the bin's walls, a heightmap cell >= "
                 f"{side['px_per_cell'][0]:.2f} x {side['px_per_cell'][1]:.2f} px" if "px_per_cell" in side else ""))
    th = rep["thresholds"]
    print(f"  limits: speed margin >= {th['min_speed_margin']:.0%}, throw clearance >= "
          f"{_cm(th['min_throw_clearance_m'])} cm, gaps box-box >= {_cm(th['min_box_gap_m'])} cm, box-bin >= "
          f"{_cm(th['min_workspace_gap_m'])} cm, box-table edge >= {_cm(th['min_table_edge_gap_m'])} cm; images: "
          f">= {th['min_pixel_margin_px']:.0f} px inside, floor seen >= {th['min_floor_visible']:.0%} (side: "
          f"{th['min_side_floor_visible']:.0%}, a heightmap cell >= {th['min_side_px_per_cell']} px), depth <= "
          f"{th['max_tracking_depth_m']:.2f} m")
    for note in rep["notes"]:
        print(f"  note: {note}")
    print("  OK: the cell is usable" if rep["ok"] else f"  INVALID: {len(rep['errors'])} problem(s)")


def cmd_check_cell(args: argparse.Namespace) -> int:
    from tossingbot.cell.drivers import cell_io_driver
    from tossingbot.cell.validation import CellError, validate_cell

    cell = load_cell(args.file)
    driver = cell_io_driver(args.driver)
    rep = validate_cell(cell, simulated=driver.simulated)
    data = rep.to_dict()
    print_cell_report(data)
    write_json(args.json, data)
    if not rep.ok:
        raise CellError(f"cell {cell.path} is not usable:\n  " + "\n  ".join(rep.errors))
    line = driver.describe(args.file)  # what the driver reads from the file ([driver.ur]), checked
    if line:
        print(line)
    if args.calibration:  # the run's checks of a side-camera calibration against this cell
        from calibration.calibration_file import CameraCalibration
        from tossingbot.cell.validation import check_calibrated_side

        driver.check(args.file, args.calibration)
        check_calibrated_side(cell, CameraCalibration.load(args.calibration), args.calibration)
        print(f"side-camera calibration {args.calibration}: its pose sees the bin")
    return 0


def cmd_make_cell(args: argparse.Namespace) -> int:
    from tossingbot.cell.generate import make_cell

    cell, rep, _ = make_cell(args.seed, args.boxes, args.out, base=args.base)
    data = rep.to_dict()
    dist = [r["distance"] for r in data["boxes"]]
    cam = cell.cameras["overhead"]
    print(f"wrote {args.out}: {len(dist)} box{'es' if len(dist) != 1 else ''} {min(dist):.3f}..{max(dist):.3f} m from "
          f"the base axis, smallest speed margin {min(r['speed_margin'] for r in data['boxes']):.1%}; overhead camera "
          f"at {np.round(cam.position, 3).tolist()} m looking straight down; validated "
          f"(`tossingbot check-cell {args.out}` prints every figure)")
    write_json(args.json, {"file": str(args.out), "seed": args.seed, **data})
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

    p = sub.add_parser("throw", help="simulator: grasp one isolated object (at its centre of mass, or --offset from "
                                     "it) and throw it to a box",
                       description="One scripted pick and physics-only throw in the simulated cell; prints the "
                                   "landing point, whether it landed in the box, the measured release state "
                                   "beside the commanded one, and how far the object turned in the fingers.")
    p.add_argument("--object", default="ball", help="object name (ball, cube, rod, hammer, screwdriver, dumbbell, "
                                                     "bracket, disc) or a URDF path")
    p.add_argument("--box", type=int, default=0, metavar="K", help="target box index")
    p.add_argument("--seed", type=seed_int, default=0)
    p.add_argument("--backend", choices=("ruckig", "toppra"), default="ruckig")
    p.add_argument("--drag", type=float, default=0.0, metavar="CD", help="aerodynamic drag coefficient (0 = off)")
    p.add_argument("--offset", type=float, default=0.0, metavar="M",
                   help="grasp M metres along the object's long axis from its centre of mass (default 0), at the "
                        "loop's grasp height (the centre of mass's height at 0)")
    p.add_argument("--residual", type=float, default=0.0, metavar="M/S",
                   help="add M/S to the ballistic horizontal release speed, as Residual-physics adds its delta "
                        "(default 0: the physics-only throw); the release point and direction stay the ballistic "
                        "ones")
    p.add_argument("--cell", default=str(DEFAULT_CELL))
    p.add_argument("--json", metavar="PATH")
    p.set_defaults(func=cmd_throw)

    p = sub.add_parser("ursim", help="run the UR controller emulator backed by the simulated robot (foreground)",
                       description="Serve RTDE (30004), dashboard (29999) and script (30003) on HOST so the real "
                                   "ur_rtde library can drive the simulated UR5. Ctrl-C to stop.")
    p.add_argument("--host", default="127.0.0.2", help="loopback address to listen on (default 127.0.0.2)")
    p.add_argument("--cell", default=str(DEFAULT_CELL))
    p.add_argument("--seed", type=seed_int, default=0)
    p.set_defaults(func=cmd_ursim)

    p = sub.add_parser("record-heightmap-stats", help="heightmap normalisation statistics from simulated bins",
                       description="Drop 12 random objects into the simulated bin N times, build the side camera's "
                                   "heightmaps and record their per-channel mean and std (Sec. III-A).")
    p.add_argument("--n", type=positive_int, default=100, help="number of images (default 100, as in the paper)")
    p.add_argument("--objects", nargs="+", default=["seen"])
    p.add_argument("--seed", type=seed_int, default=0)
    p.add_argument("--cell", default=str(DEFAULT_CELL))
    p.add_argument("--json", required=True, metavar="PATH", help="where to write the statistics")
    p.set_defaults(func=cmd_record_heightmap_stats)

    p = sub.add_parser("export-weights", help="strip a run's checkpoint to the weights that ship (no optimiser state)",
                       description="Keep the weights, model config, steps and settings of a run's checkpoint.pt; "
                                   "tossingbot/learning/checkpoints/<method>-seen.pt is what run and eval load "
                                   "by default. The replay buffer and run state stay in the run's directory.")
    p.add_argument("checkpoint", help="a run's checkpoint.pt")
    p.add_argument("--out", required=True, help="where to write the weights")
    p.add_argument("--with-optimizer", action="store_true",
                   help="keep the optimiser's state too (twice the size), which `run --continue-from` restores: "
                        "for a long run's committed weights, not for shipped ones")
    p.add_argument("--json", metavar="PATH")
    p.set_defaults(func=cmd_export_weights)

    p = sub.add_parser("average-weights", help="the mean of several snapshots of one run's weights (Polyak averaging)",
                       description="Average the weights (and batch norm's running statistics) of two or more "
                                   "snapshots of one run: its checkpoint.pt or exported weights at several step "
                                   "counts. Single-sample SGD at a constant learning rate leaves each snapshot a "
                                   "noisy point; their mean is often the better model (stochastic weight "
                                   "averaging). The file records the snapshots (averaged_from) and the newest's "
                                   "settings and step counts, and no optimiser state.")
    p.add_argument("checkpoints", nargs="+", help="two or more snapshots of one run (checkpoint.pt or exported)")
    p.add_argument("--out", required=True, help="where to write the averaged weights")
    p.add_argument("--json", metavar="PATH")
    p.set_defaults(func=cmd_average_weights)

    p = sub.add_parser("check-cell", help="check a cell file: reach, speed margins, overlaps, the cameras' views",
                       description="Validate a cell file before anything moves (tossingbot/cell/validation.py): every "
                                   "box reachable with a speed margin and clear of the throw, boxes apart from each "
                                   "other, the bin and the table's edge, every opening inside the overhead camera's "
                                   "image and not hidden, the graspable workspace inside the side camera's. Prints "
                                   "the figures per box; exits 2 naming each problem.")
    p.add_argument("file", help="the cell TOML file")
    p.add_argument("--driver", default="sim", help="the cell IO that will run it (sim: the simulator's table and "
                                                    "both cameras must be in the file; ur: its [driver.ur] section "
                                                    "is read and checked too; default sim)")
    p.add_argument("--calibration", metavar="FILE", help="a side-camera calibration file: check it as `run "
                                                         "--calibration FILE` would (intrinsics, the bin in view)")
    p.add_argument("--json", metavar="PATH", help="write the report here")
    p.set_defaults(func=cmd_check_cell)

    p = sub.add_parser("make-cell", help="write a random valid cell file (box layout and overhead camera)",
                       description="Draw N boxes in reach around the arm, outside the bin, and an overhead camera "
                                   "that sees every opening; the rest is copied from --base. The cell is validated "
                                   "(check-cell's rules) before it is written.")
    p.add_argument("--seed", type=seed_int, required=True, help="one seed, one cell")
    p.add_argument("--boxes", type=int, default=None, metavar="N", help="box count, 1..14 (default: drawn from 1..12)")
    p.add_argument("--out", required=True, metavar="FILE", help="where to write the cell TOML")
    p.add_argument("--base", default=str(DEFAULT_CELL), help="the cell the rest is copied from (default "
                                                              "configs/sim.toml)")
    p.add_argument("--json", metavar="PATH", help="write the validation report here")
    p.set_defaults(func=cmd_make_cell)
