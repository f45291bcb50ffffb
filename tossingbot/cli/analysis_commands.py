"""The commands that read run directories: ``plot``, ``progress``, ``throw-labels``, ``grasp-failures``,
``throw-fit``, ``refit`` and ``grasp-histograms``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tossingbot.cell.config import ConfigError, load_cell
from tossingbot.cli.options import check_output_file, non_negative_int, positive_float, positive_int, write_json

FIGURE_SUFFIXES = (".png", ".pdf", ".svg")  # what --out of a plotting command may be (matplotlib's formats)


def _check_figure_path(path: str) -> None:
    """Refuse a figure ``--out`` that is not a .png/.pdf/.svg file or is a run's own file, before any work."""
    if Path(path).suffix.lower() not in FIGURE_SUFFIXES:
        raise ConfigError(f"--out {path} must end in {', '.join(FIGURE_SUFFIXES)} (the figure's format)")
    check_output_file(path, "--out")


def cmd_plot(args: argparse.Namespace) -> int:
    from tossingbot.analysis.plots import plot_compare
    from tossingbot.analysis.progress import read_progress_windows
    from tossingbot.loop.log import read_log

    _check_figure_path(args.out)
    labels = args.labels or [_default_label(d) for d in args.runs]
    if len(labels) != len(args.runs):
        raise ConfigError(f"--labels gives {len(labels)} names for {len(args.runs)} runs")
    runs, windowed = {}, {}
    for label, d in zip(labels, args.runs, strict=True):
        if _is_progress_json(d):
            try:
                windowed[label] = read_progress_windows(d.split(","))
            except ValueError as e:
                raise ConfigError(str(e)) from e
        else:
            runs[label] = read_log(Path(d))
            if not runs[label]:
                raise ConfigError(f"{d}: steps.jsonl holds no step: nothing to plot")
    plot_compare(runs, args.out, j=args.window, key=args.key, title=args.title, windowed=windowed)
    print(f"wrote {args.out}: " + ", ".join([f"{k} ({len(v)} steps)" for k, v in runs.items()]
                                            + [f"{k} ({len(v)} windows)" for k, v in windowed.items()]))
    return 0


def _default_label(arg: str) -> str:
    """A run's legend name: its directory's; for progress JSON files, the first file's name, or the folder's where
    the file is a run's own ``progress*.json`` (``docs/runs/<run>/progress.json`` -> ``<run>``)."""
    first = Path(arg.split(",")[0])
    if not _is_progress_json(arg):
        return first.name
    return first.parent.name if first.stem.startswith("progress") and first.parent.name else first.stem


def _is_progress_json(arg: str) -> bool:
    """A ``plot`` argument naming progress JSON files (one, or a run's several joined by commas), not a run
    directory."""
    return all(part.endswith(".json") for part in arg.split(","))


def _report_runs(runs: list[str], report, fmt, json_path: str | None,
                 errors: tuple[type[Exception], ...] = (FileNotFoundError, KeyError, ValueError)) -> int:
    """``report(run_dir)`` of each run, printed by ``fmt(run_dir, figures)`` and written to ``json_path`` (run
    directory -> figures); an error of a kind in ``errors`` becomes a ConfigError naming the run."""
    reps = {}
    for d in runs:
        try:
            reps[d] = report(d)
        except errors as e:
            raise ConfigError(f"{d}: {e}") from e
        print(fmt(d, reps[d]))
    write_json(json_path, reps)
    return 0


def cmd_progress(args: argparse.Namespace) -> int:
    from tossingbot.analysis.progress import format_progress, progress
    from tossingbot.loop.log import read_log

    def report(d: str) -> dict:
        return progress(read_log(Path(d)), args.window, args.j, until=args.until, since=args.since)

    return _report_runs(args.runs, report,
                        format_progress, args.json, errors=(FileNotFoundError, ValueError))


def cmd_throw_labels(args: argparse.Namespace) -> int:
    from tossingbot.analysis.throw_labels import format_throw_labels, throw_label_report
    from tossingbot.loop.log import read_log

    def report(d: str) -> dict:
        return throw_label_report(read_log(Path(d)), _run_cell(d), args.window, args.grasps_from, args.grasps_until,
                                  args.grasp_axis)

    return _report_runs(args.runs, report, format_throw_labels, args.json)


def _run_cell(run_dir: str):
    """The cell a run ran in: the file its ``run.json`` names (ValueError naming the file otherwise)."""
    path = Path(run_dir) / "run.json"
    try:
        saved_settings = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path} cannot be read as JSON ({e})") from None
    if not isinstance(saved_settings, dict) or not isinstance(saved_settings.get("cell"), str):
        raise ValueError(f"{path} is not a run's settings (a JSON object naming its 'cell')")
    return load_cell(saved_settings["cell"])


def cmd_grasp_failures(args: argparse.Namespace) -> int:
    from tossingbot.analysis.grasp_failures import across_wall_clearance, format_grasp_failures, grasp_failure_report
    from tossingbot.loop.log import read_log

    def report(d: str) -> dict:
        cell = _run_cell(d)
        near = across_wall_clearance(cell) if args.wall_distance is None else args.wall_distance
        return grasp_failure_report(read_log(Path(d)), cell.workspace.x, cell.workspace.y, near,
                                    args.repeat_radius, since=args.since, until=args.until)

    return _report_runs(args.runs, report, format_grasp_failures, args.json)


def cmd_throw_fit(args: argparse.Namespace) -> int:
    from tossingbot.analysis.throw_fit import format_throw_fit, throw_fit

    return _report_runs(args.runs, lambda d: throw_fit(d, args.samples), format_throw_fit, args.json)


def cmd_refit(args: argparse.Namespace) -> int:
    from tossingbot.analysis.refit import format_refit, refit

    return _report_runs(args.runs, lambda d: refit(d, args.updates, args.every, args.grasps_from, threads=args.threads),
                        format_refit, args.json)


def cmd_grasp_histograms(args: argparse.Namespace) -> int:
    from tossingbot.analysis.grasp_histograms import plot_grasp_histograms
    from tossingbot.loop.log import read_log

    _check_figure_path(args.out)
    counts = plot_grasp_histograms(read_log(Path(args.run)), args.out, title=args.title)
    print(f"wrote {args.out}: " + "; ".join(f"{k}: " + ", ".join(f"{n} {c}" for c, n in v.items())
                                              for k, v in counts.items()))
    write_json(args.json, counts)
    return 0


def add_analysis_commands(sub) -> None:
    p = sub.add_parser("plot", help="Fig. 8-style success curves of several runs on one plot",
                       description="Throw (or grasp) success over training steps, measured as the paper's Fig. 8: "
                                   "successes over the last --window attempts / --window (for a run directory); for "
                                   "progress JSON files, the successes per step of each of their windows.")
    p.add_argument("runs", nargs="+",
                   help="run directories (each with steps.jsonl), or a run's `tossingbot progress --json` files "
                        "(one run each; a run's several files joined by commas, e.g. its windows before and after a "
                        "continuation): the committed form of a run whose log is gone, drawn per window")
    p.add_argument("--labels", nargs="+", help="legend names (default: the directory or file names)")
    p.add_argument("--key", choices=("throw_success", "grasp_success"), default="throw_success")
    p.add_argument("--window", type=positive_int, default=1000,
                   help="attempts in the measure (default 1000, the paper's j)")
    p.add_argument("--title", default="")
    p.add_argument("--out", required=True, help="the figure: a .png, .pdf or .svg file")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("progress", help="a run's greedy grasp and throw success per window of training steps",
                       description="From each run's steps.jsonl: per window of steps, the success of the grasps and "
                                   "throws the network chose (exploration left out), and over all steps; and the "
                                   "paper's Fig. 8 measure at the last step.")
    p.add_argument("runs", nargs="+", help="run directories (each with steps.jsonl)")
    p.add_argument("--window", type=positive_int, default=200, help="steps per window (default 200)")
    p.add_argument("--j", type=positive_int, default=1000, help="attempts in the Fig. 8 measure (default 1000)")
    p.add_argument("--until", type=int, metavar="STEP",
                   help="only the steps before STEP (to compare runs at the same step count)")
    p.add_argument("--from", type=int, metavar="STEP", dest="since",
                   help="only the steps from STEP on; the windows begin there (to compare runs whose logs begin at "
                        "different steps, continued ones, over the same windows)")
    p.add_argument("--json", metavar="PATH", help="write the figures here (run directory -> figures)")
    p.set_defaults(func=cmd_progress)

    p = sub.add_parser("throw-labels", help="what a run's throwing head was taught: residual labels, hits and misses",
                       description="From each run's steps.jsonl and cell: per window of steps, the residual labels "
                                   "delta_bar = v - v_hat(landing) (m/s) of the throws whose landing was observed, "
                                   "hits and misses apart, and the mean offset the method added to physics; then "
                                   "the same by where the fingers held the object (simulated runs).")
    p.add_argument("runs", nargs="+", help="run directories (each with steps.jsonl and run.json)")
    p.add_argument("--window", type=positive_int, default=500, help="steps per window (default 500)")
    p.add_argument("--grasps-from", dest="grasps_from", type=int, default=0, metavar="STEP",
                   help="the table by grasp (distance from the object's centre of mass) counts steps from STEP on "
                        "(default 0)")
    p.add_argument("--grasps-until", dest="grasps_until", type=int, default=None, metavar="STEP",
                   help="... up to step STEP, inclusive (default: the last)")
    p.add_argument("--grasp-axis", dest="grasp_axis", choices=("x", "y", "z"), default=None,
                   help="add a table by the grasp's signed offset from the centre of mass along this axis of the "
                        "object's frame (the long axis of the hammer, rod and screwdriver is x), which tells a "
                        "grasp on one side of the centre of mass from one on the other")
    p.add_argument("--json", metavar="PATH", help="write the figures here (run directory -> figures)")
    p.set_defaults(func=cmd_throw_labels)

    p = sub.add_parser("grasp-failures", help="where a run's greedy grasps failed: object, bin walls, the network's p",
                       description="From each run's steps.jsonl and cell (simulated runs logged since 2026-12-22): "
                                   "the greedy grasps' success by the object they went for, at a bin wall or away "
                                   "from the walls, and by the network's predicted probability; the failures by "
                                   "object, and how many came straight after a failure at the same spot.")
    p.add_argument("runs", nargs="+", help="run directories (each with steps.jsonl and run.json), e.g. an eval's --out")
    p.add_argument("--wall-distance", dest="wall_distance", type=positive_float, default=None, metavar="M",
                   help="a grasp point nearer a wall than M m is at a wall (default: from the cell, the open fingers' "
                        "half-extent plus the wall margin, where a grasp across the wall no longer fits; 0.083 in "
                        "configs/sim.toml)")
    p.add_argument("--repeat-radius", dest="repeat_radius", type=positive_float, default=0.06, metavar="M",
                   help="a failure within M m of the step before's failed grasp is a repeat (default 0.06)")
    p.add_argument("--from", type=int, metavar="STEP", dest="since", help="only the steps from STEP on")
    p.add_argument("--until", type=int, metavar="STEP", help="only the steps before STEP")
    p.add_argument("--json", metavar="PATH", help="write the figures here (run directory -> figures)")
    p.set_defaults(func=cmd_grasp_failures)

    p = sub.add_parser("throw-fit", help="how well a run's throwing head fits its own throw labels",
                       description="The checkpoint's throwing head at the newest throw-labelled replay samples' "
                                   "executed pixels, against their labels (m/s), by label size; batch norm with "
                                   "its running statistics (test mode) and with the sample's own (training mode).")
    p.add_argument("runs", nargs="+", help="run directories (each with checkpoint.pt, replay/ and run.json)")
    p.add_argument("--samples", type=positive_int, default=200,
                   help="the newest throw-labelled samples (default 200)")
    p.add_argument("--json", metavar="PATH", help="write the figures here (run directory -> figures)")
    p.set_defaults(func=cmd_throw_fit)

    p = sub.add_parser("refit", help="whether more SGD updates make a run's residual grasp-dependent",
                       description="The run's checkpoint trained --updates more updates on a copy of its replay (the "
                                   "run's directory is not touched), and every --every updates its residual at the "
                                   "greedy throws from --grasps-from on, by the grasp's distance from the object's "
                                   "centre of mass, beside the labels stored for them (simulated runs).")
    p.add_argument("runs", nargs="+", help="run directories (each with checkpoint.pt, replay/, steps.jsonl, run.json)")
    p.add_argument("--updates", type=positive_int, default=3000, help="more updates (default 3000)")
    p.add_argument("--every", type=positive_int, default=500, help="updates between measurements (default 500)")
    p.add_argument("--grasps-from", dest="grasps_from", type=non_negative_int, default=0, metavar="STEP",
                   help="the greedy throws measured are those from step STEP on (default 0)")
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads (default 1)")
    p.add_argument("--json", metavar="PATH", help="write the figures here (run directory -> figures)")
    p.set_defaults(func=cmd_refit)

    p = sub.add_parser("grasp-histograms", help="Fig. 9-10: where on each object the grasps of a run closed",
                       description="2-D histograms of the grasps of a simulated run in each object's frame: all "
                                   "successful grasps, those that led to successful throws, and to failed ones.")
    p.add_argument("run", help="run directory (with steps.jsonl)")
    p.add_argument("--out", required=True, help="the figure: a .png, .pdf or .svg file")
    p.add_argument("--title", default="")
    p.add_argument("--json", metavar="PATH", help="write the counts per object here")
    p.set_defaults(func=cmd_grasp_histograms)
