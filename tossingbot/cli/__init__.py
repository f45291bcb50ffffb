"""The ``tossingbot`` command line. Every subcommand has ``--help``; those that report figures take ``--json``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from drivers.interface import DriverError
from planning.errors import PlanningError
from tossingbot.cell.config import DEFAULT_CELL, ConfigError, load_cell


def _write_json(path: str | None, data: dict) -> None:
    if path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(p.suffix + ".tmp")
        tmp.write_text(json.dumps(data, indent=1))
        tmp.replace(p)
        print(f"wrote {p}")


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
    _write_json(args.json, data)
    return 0


def cmd_bench_planners(args: argparse.Namespace) -> int:
    from tossingbot.bench.planners import bench_planners, print_report

    report = bench_planners(load_cell(args.cell), n=args.n, seed=args.seed)
    print_report(report)
    _write_json(args.json, report)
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
    _write_json(args.json, d)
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


def cmd_record_stats(args: argparse.Namespace) -> int:
    from tossingbot.bench.heightmap_stats import record_sim_heightmap_stats

    stats = record_sim_heightmap_stats(args.cell, n=args.n, seed=args.seed, objects=tuple(args.objects))
    path = stats.save(args.json)
    print(f"heightmap statistics from {args.n} simulated bins: colour mean {np.round(stats.color_mean, 4).tolist()}, "
          f"std {np.round(stats.color_std, 4).tolist()}; height mean {stats.height_mean:.4f} m, "
          f"std {stats.height_std:.4f} m")
    print(f"wrote {path}")
    return 0


def cmd_bench_grasps(args: argparse.Namespace) -> int:
    from drivers.pybullet.objects import resolve_objects
    from tossingbot.bench.grasps import bench_grasps, print_report

    report = bench_grasps(load_cell(args.cell), resolve_objects(args.objects), trials=args.trials, seed=args.seed)
    print_report(report)
    _write_json(args.json, report)
    return 0


def cmd_bench_inference(args: argparse.Namespace) -> int:
    from tossingbot.bench.inference import bench_inference, print_report
    from tossingbot.learning.model import CPU_DEFAULT_WIDTH

    widths = tuple(args.widths) if args.widths else (CPU_DEFAULT_WIDTH, 1.0)
    threads = tuple(int(t) for t in args.threads.split(",")) if args.threads else None
    report = bench_inference(widths=widths, devices=tuple(args.devices) if args.devices else None,
                             repeats=args.repeats, threads=threads,
                             precisions=("fp32", "bf16") if args.bf16 else ("fp32",))
    print_report(report)
    _write_json(args.json, report)
    return 0


def cmd_bench_throws(args: argparse.Namespace) -> int:
    from drivers.pybullet.objects import resolve_objects
    from tossingbot.bench.throws import bench_throws, print_report

    report = bench_throws(load_cell(args.cell), resolve_objects(args.objects), seed=args.seed, backend=args.backend)
    print_report(report)
    _write_json(args.json, report)
    return 0


def cmd_bench_landing(args: argparse.Namespace) -> int:
    from tossingbot.perception.landing import landing_accuracy, print_report

    def progress(k: int, n: int, row: dict) -> None:
        print(f"\r{k}/{n} throws", end="", file=sys.stderr, flush=True)

    report = landing_accuracy(load_cell(args.cell), args.throws, args.seed, args.noise, tuple(args.objects),
                              args.aim_spread, capture_during=not args.no_during, progress=progress)
    print(file=sys.stderr)
    print_report(report)
    _write_json(args.json, report)
    return 0


def cmd_bench_control(args: argparse.Namespace) -> int:
    from drivers.ursim.process import emulator_process
    from tossingbot.bench.control import bench_control, print_report

    cell = load_cell(args.cell)
    if args.emulator:
        with emulator_process(args.host, extra_args=["--cell", args.cell]) as host:
            report = bench_control(cell, periods=args.periods, emulator_host=host)
    else:
        report = bench_control(cell, periods=args.periods)
    print_report(report)
    _write_json(args.json, report)
    return 0


def _settings_from(args: argparse.Namespace):
    from tossingbot.loop.settings import RunSettings

    kw = {k: getattr(args, k) for k in ("method", "objects", "cell", "device", "width", "seed", "grasp_label",
                                          "explored_miss_label", "throw_loss", "huber_delta", "landing_estimate",
                                          "anneal_steps", "checkpoint_every",
                                          "stats", "noise", "drag", "driver",
                                          "updates_per_step", "threads", "infer_threads", "precision", "calibration",
                                          "pop_updates", "pop_scenes")
          if getattr(args, k, None) is not None}
    return RunSettings(**kw)


def _checkpoint_from(args: argparse.Namespace) -> str | None:
    """--checkpoint, else the shipped weights for --method (tossingbot.learning.pretrained) unless --from-scratch."""
    if args.checkpoint:
        if args.from_scratch:
            raise ConfigError("--checkpoint and --from-scratch exclude each other")
        return args.checkpoint
    if args.from_scratch or getattr(args, "resume", None):
        return None
    from tossingbot.learning.pretrained import default_weights

    path = default_weights(args.method)
    return str(path) if path else None


def cmd_run(args: argparse.Namespace) -> int:
    from tossingbot.analysis.summary import summarize
    from tossingbot.loop.run import run

    out = Path(args.resume or args.out)
    records = run(_settings_from(args), args.steps, out, checkpoint=_checkpoint_from(args), resume=bool(args.resume),
                  video=args.video)
    from dataclasses import asdict

    summary = summarize([asdict(r) for r in records])
    print(f"{len(records)} steps: grasp success {summary['grasp_success']:.0%}, throw success "
          f"{summary['throw_success']:.0%}; log {out / 'steps.jsonl'}, checkpoint {out / 'checkpoint.pt'}, "
          f"plots {out / 'plots'}")
    _write_json(args.json, summary)
    return 0


def _eval_records(args: argparse.Namespace):
    import tempfile
    from dataclasses import asdict

    from tossingbot.loop.run import run
    from tossingbot.loop.settings import eval_settings

    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="tossingbot-eval-"))
    records = run(eval_settings(_settings_from(args)), args.steps, out, checkpoint=_checkpoint_from(args))
    return [asdict(r) for r in records], out


def cmd_eval(args: argparse.Namespace) -> int:
    from tossingbot.analysis.summary import summarize

    records, out = _eval_records(args)
    s = summarize(records)
    print(f"eval ({args.method}, objects {' '.join(args.objects)}, {s['steps']} test steps, "
          f"no exploration, no training)")
    print(f"  {'object':14s} {'throws':>7s} {'throwing %':>11s}")
    for name, r in s["per_object"].items():
        print(f"  {name:14s} {r['throws']:7d} {100 * r['throw_success']:10.1f}")
    print(f"  {'all':14s} grasping {100 * s['grasp_success']:.1f} %, throwing {100 * s['throw_success']:.1f} % "
          f"(of steps); throwing given a grasp {100 * (s['throw_success_given_grasp'] or 0):.1f} %")
    print(f"  log {out / 'steps.jsonl'}")
    _write_json(args.json, s)
    return 0


def cmd_bench_mpph(args: argparse.Namespace) -> int:
    from tossingbot.bench.mpph import mpph_from_records, print_report

    records, _ = _eval_records(args)
    rep = mpph_from_records(records)
    rep.update({"bench": "mpph", "method": args.method, "objects": args.objects, "checkpoint": args.checkpoint})
    print_report(rep)
    _write_json(args.json, rep)
    return 0


def cmd_grasp_histograms(args: argparse.Namespace) -> int:
    from tossingbot.analysis.grasp_histograms import plot_grasp_histograms
    from tossingbot.loop.log import read_log

    counts = plot_grasp_histograms(read_log(Path(args.run)), args.out, title=args.title)
    print(f"wrote {args.out}: " + "; ".join(f"{k}: " + ", ".join(f"{n} {c}" for c, n in v.items())
                                              for k, v in counts.items()))
    _write_json(args.json, counts)
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from tossingbot.analysis.plots import plot_compare
    from tossingbot.loop.log import read_log

    labels = args.labels or [Path(d).name for d in args.runs]
    if len(labels) != len(args.runs):
        raise ConfigError(f"--labels gives {len(labels)} names for {len(args.runs)} runs")
    runs = {label: read_log(Path(d)) for label, d in zip(labels, args.runs, strict=True)}
    plot_compare(runs, args.out, j=args.window, key=args.key, title=args.title)
    print(f"wrote {args.out}: " + ", ".join(f"{k} ({len(v)} steps)" for k, v in runs.items()))
    return 0


def cmd_progress(args: argparse.Namespace) -> int:
    from tossingbot.analysis.progress import format_progress, progress
    from tossingbot.loop.log import read_log

    reps = {}
    for d in args.runs:
        try:
            reps[d] = progress(read_log(Path(d)), args.window, args.j)
        except (FileNotFoundError, ValueError) as e:
            raise ConfigError(f"{d}: {e}") from e
        print(format_progress(d, reps[d]))
    _write_json(args.json, reps)
    return 0


def cmd_throw_labels(args: argparse.Namespace) -> int:
    from tossingbot.analysis.throw_labels import format_throw_labels, throw_label_report
    from tossingbot.loop.log import read_log

    reps = {}
    for d in args.runs:
        try:
            run = json.loads((Path(d) / "run.json").read_text())
            reps[d] = throw_label_report(read_log(Path(d)), load_cell(run.get("cell")), args.window,
                                         args.grasps_from)
        except (FileNotFoundError, KeyError, ValueError) as e:
            raise ConfigError(f"{d}: {e}") from e
        print(format_throw_labels(d, reps[d]))
    _write_json(args.json, reps)
    return 0


def cmd_export_weights(args: argparse.Namespace) -> int:
    from tossingbot.learning.pretrained import export_weights

    info = export_weights(args.checkpoint, args.out)
    print(f"wrote {info['path']} ({info['bytes'] / 1e6:.1f} MB): width {info['width']}, {info['run_steps']} steps, "
          f"{info['train_steps']} training updates, method {info['settings'].get('method')}")
    _write_json(args.json, info)
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    from calibration.errors import CalibrationError
    from tossingbot.cli.calibrate import run_calibrate, write_board_file

    if args.print_board:
        print(f"wrote {write_board_file(args.print_board)} (print at 100 % scale)")
        return 0
    try:
        rep, _ = run_calibrate(args.driver, args.cell, args.camera, args.method, args.noise, args.poses, args.seed,
                               args.out, args.host, args.serial, args.prior_position, args.prior_look_at)
    except CalibrationError as e:
        print(f"tossingbot calibrate: error: {e}", file=sys.stderr)
        return 2
    _write_json(args.json, rep)
    return 0


def _add_run_options(p: argparse.ArgumentParser, steps: int) -> None:
    from tossingbot.learning.methods import METHODS

    p.add_argument("--steps", type=int, default=steps)
    p.add_argument("--method", choices=METHODS, default="residual")
    p.add_argument("--objects", nargs="+", default=["seen"], help="named sets (seen, unseen, balls, ...) or URDF paths")
    p.add_argument("--cell", default=str(DEFAULT_CELL))
    p.add_argument("--checkpoint", help="start from this checkpoint (default: the shipped weights for --method)")
    p.add_argument("--from-scratch", dest="from_scratch", action="store_true",
                   help="start from a freshly initialised network, not the shipped weights")
    p.add_argument("--driver", choices=("sim", "ur"), default="sim",
                   help="sim: the simulated cell; ur: a UR over ur_rtde with RealSense cameras, or the emulator "
                        "(`tossingbot ursim`), as the cell file's [driver.ur] section says (needs --calibration)")
    p.add_argument("--calibration", metavar="FILE", type=lambda x: str(Path(x).resolve()),
                   help="the side camera's calibration file (JSON from `tossingbot calibrate`); required with "
                        "--driver ur")
    p.add_argument("--device", default="cpu")
    p.add_argument("--width", type=float, help="network width multiplier (default: 0.25 on CPU, 1.0 on CUDA)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--grasp-label", dest="grasp_label", choices=("throw", "gripper"), default="throw",
                   help="grasp supervision (Sec. VI): throw (the throw landed in the target box, default) or "
                        "gripper (the fingers hold something)")
    p.add_argument("--throw-loss", dest="throw_loss", choices=("all", "grasp-label"),
                   help="which observed throws train the throwing head: grasp-label (default: only those whose "
                        "grasp label is 1, the paper's L_g + y_i L_t as written; with --grasp-label throw, the hits) "
                        "or all (every throw whose landing was seen: the default before session 5)")
    p.add_argument("--huber-delta", dest="huber_delta", type=float, metavar="M/S",
                   help="the throw loss's Huber delta in m/s (default 1.0; the paper does not give it): errors beyond "
                        "it pull linearly, so a small delta (e.g. 0.1) learns about the per-pixel median of the labels "
                        "rather than their mean, and a few far-off labels (grasps far from the centre of mass) "
                        "weigh less")
    p.add_argument("--landing-estimate", dest="landing_estimate", choices=("box", "rest"),
                   help="where a throw's label places its landing: box (default: a landing in a box at that box's "
                        "target, the paper's \"which bin it landed in\") or rest (the object's rest point, seen by the "
                        "overhead camera: the default before session 6; past the landing by how far it bounced)")
    p.add_argument("--explored-miss-label", dest="explored_miss_label", choices=("throw", "gripper"),
                   help="with --grasp-label throw, the label of a grasp whose throw missed at an explored (random) "
                        "speed: throw (the miss, default: the paper's words) or gripper (the fingertip check; a "
                        "variant: a random speed's miss says nothing about the grasp)")
    p.add_argument("--stats", help="heightmap normalisation statistics (default configs/heightmap_stats_sim.json)")
    p.add_argument("--noise", action="store_true", default=None, help="camera noise model on")
    p.add_argument("--threads", type=int, help="torch threads for training (default 1, beside the simulator)")
    p.add_argument("--precision", choices=("auto", "fp32", "bf16"),
                   help="network arithmetic (default auto: bf16 autocast on CPUs with native bf16, else fp32)")
    p.add_argument("--infer-threads", dest="infer_threads", type=int,
                   help="torch threads for inference (default 2: the robot waits for it)")
    p.add_argument("--drag", type=float, help="aerodynamic drag coefficient of the objects (default 0)")
    p.add_argument("--json", metavar="PATH")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="tossingbot", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("run", help="the main job: learn to grasp and throw by trial and error (simulator)",
                       description="Algorithm 1: capture, infer, grasp, throw, track the landing, store, train "
                                   "(in parallel). Writes steps.jsonl, checkpoint.pt, replay/ and plots/ to --out.")
    _add_run_options(r, steps=1000)
    r.add_argument("--out", default="runs/latest", help="run directory (default runs/latest)")
    r.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its last checkpoint")
    r.add_argument("--video", metavar="FILE.mp4", help="record the simulated cell to this MP4 (slows the run)")
    r.add_argument("--anneal-steps", dest="anneal_steps", type=int, help="epsilon 0.5 -> 0.1 over this many steps")
    r.add_argument("--checkpoint-every", dest="checkpoint_every", type=int, help="steps between checkpoints")
    r.add_argument("--updates-per-step", dest="updates_per_step", type=int,
                   help="extra synchronous training updates after each step (default 0: background only)")
    r.add_argument("--pop-updates", dest="pop_updates", type=int,
                   help="Regression-PoP: pre-training updates of the throwing head on the physics v_hat before "
                        "step 0 (default 500; only for a fresh --method regression-pop run)")
    r.add_argument("--pop-scenes", dest="pop_scenes", type=int,
                   help="Regression-PoP: bin fills the pre-training sees (default 4; the bin is reset between "
                        "them: on a real cell, 1 pre-trains on the bin as it is)")
    r.set_defaults(func=cmd_run)

    e = sub.add_parser("eval", help="test mode (no exploration, no training): grasp and throw success per object",
                       description="Runs the loop in test mode and prints the paper's table for the run.")
    _add_run_options(e, steps=300)
    e.add_argument("--out", help="where to keep the test log (default: a temporary directory)")
    e.set_defaults(func=cmd_eval)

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

    t = sub.add_parser("throw", help="simulator: grasp one isolated object at its centre of mass and throw it to a box",
                       description="One scripted pick and physics-only throw in the simulated cell; prints the "
                                   "landing point, whether it landed in the box, and the measured release state "
                                   "beside the commanded one.")
    t.add_argument("--object", default="ball", help="object name (ball, cube, rod, hammer, screwdriver, dumbbell, "
                                                     "bracket, disc) or a URDF path")
    t.add_argument("--box", type=int, default=0, metavar="K", help="target box index")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--backend", choices=("ruckig", "toppra"), default="ruckig")
    t.add_argument("--drag", type=float, default=0.0, metavar="CD", help="aerodynamic drag coefficient (0 = off)")
    t.add_argument("--cell", default=str(DEFAULT_CELL))
    t.add_argument("--json", metavar="PATH")
    t.set_defaults(func=cmd_throw)

    u = sub.add_parser("ursim", help="run the UR controller emulator backed by the simulated robot (foreground)",
                       description="Serve RTDE (30004), dashboard (29999) and script (30003) on HOST so the real "
                                   "ur_rtde library can drive the simulated UR5. Ctrl-C to stop.")
    u.add_argument("--host", default="127.0.0.2", help="loopback address to listen on (default 127.0.0.2)")
    u.add_argument("--cell", default=str(DEFAULT_CELL))
    u.add_argument("--seed", type=int, default=0)
    u.set_defaults(func=cmd_ursim)

    hs = sub.add_parser("record-heightmap-stats", help="heightmap normalisation statistics from simulated bins",
                        description="Drop 12 random objects into the simulated bin N times, build the side camera's "
                                    "heightmaps and record their per-channel mean and std (Sec. III-A).")
    hs.add_argument("--n", type=int, default=100, help="number of images (default 100, as in the paper)")
    hs.add_argument("--objects", nargs="+", default=["seen"])
    hs.add_argument("--seed", type=int, default=0)
    hs.add_argument("--cell", default=str(DEFAULT_CELL))
    hs.add_argument("--json", required=True, metavar="PATH", help="where to write the statistics")
    hs.set_defaults(func=cmd_record_stats)

    pl = sub.add_parser("plot", help="Fig. 8-style success curves of several runs on one plot",
                        description="Throw (or grasp) success over training steps, measured as the paper's Fig. 8: "
                                    "successes over the last --window attempts / --window.")
    pl.add_argument("runs", nargs="+", help="run directories (each with steps.jsonl)")
    pl.add_argument("--labels", nargs="+", help="legend names (default: the directory names)")
    pl.add_argument("--key", choices=("throw_success", "grasp_success"), default="throw_success")
    pl.add_argument("--window", type=int, default=1000, help="attempts in the measure (default 1000, the paper's j)")
    pl.add_argument("--title", default="")
    pl.add_argument("--out", required=True, help="PNG file")
    pl.set_defaults(func=cmd_plot)

    pr = sub.add_parser("progress", help="a run's greedy grasp and throw success per window of training steps",
                        description="From each run's steps.jsonl: per window of steps, the success of the grasps and "
                                    "throws the network chose (exploration left out), and over all steps; and the "
                                    "paper's Fig. 8 measure at the last step.")
    pr.add_argument("runs", nargs="+", help="run directories (each with steps.jsonl)")
    pr.add_argument("--window", type=int, default=200, help="steps per window (default 200)")
    pr.add_argument("--j", type=int, default=1000, help="attempts in the Fig. 8 measure (default 1000)")
    pr.add_argument("--json", metavar="PATH", help="write the figures here (run directory -> figures)")
    pr.set_defaults(func=cmd_progress)

    tl = sub.add_parser("throw-labels", help="what a run's throwing head was taught: residual labels, hits and misses",
                        description="From each run's steps.jsonl and cell: per window of steps, the residual labels "
                                    "delta_bar = v - v_hat(landing) (m/s) of the throws whose landing was observed, "
                                    "hits and misses apart, and the mean offset the method added to physics; then "
                                    "the same by where the fingers held the object (simulated runs).")
    tl.add_argument("runs", nargs="+", help="run directories (each with steps.jsonl and run.json)")
    tl.add_argument("--window", type=int, default=500, help="steps per window (default 500)")
    tl.add_argument("--grasps-from", dest="grasps_from", type=int, default=0, metavar="STEP",
                    help="the table by grasp (distance from the object's centre of mass) counts steps from STEP on "
                         "(default 0)")
    tl.add_argument("--json", metavar="PATH", help="write the figures here (run directory -> figures)")
    tl.set_defaults(func=cmd_throw_labels)

    gh = sub.add_parser("grasp-histograms", help="Fig. 9-10: where on each object the grasps of a run closed",
                        description="2-D histograms of the grasps of a simulated run in each object's frame: all "
                                    "successful grasps, those that led to successful throws, and to failed ones.")
    gh.add_argument("run", help="run directory (with steps.jsonl)")
    gh.add_argument("--out", required=True, help="PNG file")
    gh.add_argument("--title", default="")
    gh.add_argument("--json", metavar="PATH", help="write the counts per object here")
    gh.set_defaults(func=cmd_grasp_histograms)

    x = sub.add_parser("export-weights", help="strip a run's checkpoint to the weights that ship (no optimiser state)",
                       description="Keep the weights, model config, steps and settings of a run's checkpoint.pt; "
                                   "tossingbot/learning/checkpoints/<method>-seen.pt is what run and eval load "
                                   "by default.")
    x.add_argument("checkpoint", help="a run's checkpoint.pt")
    x.add_argument("--out", required=True, help="where to write the weights")
    x.add_argument("--json", metavar="PATH")
    x.set_defaults(func=cmd_export_weights)

    b = sub.add_parser("bench", help="benchmarks (they print figures and write JSON)")
    bsub = b.add_subparsers(dest="bench", required=True, metavar="BENCH")
    bp = bsub.add_parser("planners", help="Ruckig vs TOPP-RA throw planning over random targets and start states")
    bp.add_argument("--n", type=int, default=200, help="number of random throws (default 200)")
    bp.add_argument("--seed", type=int, default=0)
    bp.add_argument("--cell", default=str(DEFAULT_CELL))
    bp.add_argument("--json", metavar="PATH", help="write the figures here")
    bp.set_defaults(func=cmd_bench_planners)
    bg = bsub.add_parser("grasps", help="centre-of-mass grasps of isolated objects: how often they hold the lift")
    bg.add_argument("--objects", nargs="+", default=["seen"], help="object names, sets or URDF paths")
    bg.add_argument("--trials", type=int, default=20)
    bg.add_argument("--seed", type=int, default=0)
    bg.add_argument("--cell", default=str(DEFAULT_CELL))
    bg.add_argument("--json", metavar="PATH")
    bg.set_defaults(func=cmd_bench_grasps)
    bm = bsub.add_parser("mpph", help="mean picks per hour from robot time, with the per-phase cycle breakdown")
    _add_run_options(bm, steps=100)
    bm.add_argument("--out", help="where to keep the test log (default: a temporary directory)")
    bm.set_defaults(func=cmd_bench_mpph)
    bi = bsub.add_parser("inference", help="one 16-rotation forward pass: batched vs a per-rotation loop")
    bi.add_argument("--widths", nargs="+", type=float, help="width multipliers (default: the CPU default and 1.0)")
    bi.add_argument("--devices", nargs="+", help="cpu and/or cuda (default: cpu, plus cuda when available)")
    bi.add_argument("--repeats", type=int, default=5)
    bi.add_argument("--threads", help="comma-separated torch thread counts to compare, e.g. 1,2")
    bi.add_argument("--bf16", action="store_true", help="also measure bf16 autocast (channels-last)")
    bi.add_argument("--json", metavar="PATH")
    bi.set_defaults(func=cmd_bench_inference)
    bt = bsub.add_parser("throws", help="scripted physics-only throws of isolated objects into every box")
    bt.add_argument("--objects", nargs="+", default=["ball"], help="object names, sets or URDF paths")
    bt.add_argument("--seed", type=int, default=0)
    bt.add_argument("--backend", choices=("ruckig", "toppra"), default="ruckig")
    bt.add_argument("--cell", default=str(DEFAULT_CELL))
    bt.add_argument("--json", metavar="PATH")
    bt.set_defaults(func=cmd_bench_throws)
    bl = bsub.add_parser("landing", help="landing tracking (overhead camera) vs simulator truth over scripted throws")
    bl.add_argument("--throws", type=int, default=200, help="number of throws (default 200)")
    bl.add_argument("--seed", type=int, default=0)
    bl.add_argument("--noise", action="store_true", help="camera noise model on")
    bl.add_argument("--objects", nargs="+", default=["seen"], help="object names, sets or URDF paths")
    bl.add_argument("--aim-spread", dest="aim_spread", type=float, default=0.10,
                    help="m, uniform aim offset in x and y so that some throws miss (default 0.10)")
    bl.add_argument("--no-during", dest="no_during", action="store_true",
                    help="track from the final image only (no frames during the fall)")
    bl.add_argument("--cell", default=str(DEFAULT_CELL))
    bl.add_argument("--json", metavar="PATH")
    bl.set_defaults(func=cmd_bench_landing)
    bc = bsub.add_parser("control", help="servo-loop jitter against the UR emulator; simulator real-time factor")
    bc.add_argument("--periods", type=int, default=2500, help="servo periods streamed (default 2500 = 5 s)")
    bc.add_argument("--emulator", action="store_true", help="also run the loop through ur_rtde + the emulator")
    bc.add_argument("--host", default=None, help="loopback address for the emulator (default: a free 127.0.0.x)")
    bc.add_argument("--cell", default=str(DEFAULT_CELL))
    bc.add_argument("--json", metavar="PATH")
    bc.set_defaults(func=cmd_bench_control)
    from tossingbot.cli.calibrate import add_calibrate_options

    add_calibrate_options(sub.add_parser(
        "calibrate", help="camera-to-robot calibration: ChArUco hand-eye and the paper's depth method",
        description="Moves the board on the gripper through automatically chosen poses, solves the camera's pose "
                    "with each method; in the simulator, prints the errors against the true camera pose."),
        cmd_calibrate)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (PlanningError, ConfigError, DriverError, FileNotFoundError, ValueError) as e:  # bad input: no traceback
        print(f"tossingbot {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
