"""``tossingbot run`` and ``tossingbot eval`` (and the options ``bench mpph`` shares with eval).

Their options are the ``RunSettings`` fields (``tossingbot.loop.settings``: each field's flag, help and choices
are declared there, beside its default and validation), plus the options of the command itself.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import Field
from pathlib import Path

from tossingbot.cell.config import ConfigError
from tossingbot.cli.options import (
    add_dataclass_options,
    add_json_option,
    dataclass_from_args,
    non_negative_int,
    percent,
    positive_int,
    write_json,
)


def _not_training(f: Field) -> bool:
    return not f.metadata.get("training", False)


def _not_testing(f: Field) -> bool:
    return not f.metadata.get("testing", False)


def add_run_options(p: argparse.ArgumentParser, steps: int, training: bool) -> None:
    """The options of a loop run: ``--steps``, where its network starts, and the ``RunSettings`` fields (those
    marked ``training`` only where the run trains, those marked ``testing`` only where it does not)."""
    from tossingbot.loop.settings import RunSettings

    p.add_argument("--steps", type=positive_int, default=steps, help=f"steps to run, >= 1 (default {steps})")
    p.add_argument("--checkpoint", help="start from this checkpoint (default: the shipped weights for --method)")
    p.add_argument("--from-scratch", dest="from_scratch", action="store_true",
                   help="start from a freshly initialised network, not the shipped weights")
    add_dataclass_options(p, RunSettings, where=_not_testing if training else _not_training)


def add_eval_options(p: argparse.ArgumentParser, steps: int) -> None:
    """The options of a test-mode run (``eval``, ``bench mpph``): no training options, a log kept aside, a
    trained network's word for when the bin is reset (``TEST_RESET_BELOW_PROBABILITY``, ``TEST_BIN_RESET``), grasps
    whose open fingers land clear (``TEST_FINGER_LANDING``), failed grasps not repeated on an unchanged patch
    (``TEST_FAILED_GRASPS``), and fp32 arithmetic (``TEST_PRECISION``)."""
    from tossingbot.loop.settings import (
        TEST_BIN_RESET,
        TEST_FAILED_GRASPS,
        TEST_FINGER_LANDING,
        TEST_PRECISION,
        TEST_RESET_BELOW_PROBABILITY,
    )

    add_run_options(p, steps=steps, training=False)
    p.set_defaults(reset_below_probability=TEST_RESET_BELOW_PROBABILITY, precision=TEST_PRECISION,
                   finger_landing=TEST_FINGER_LANDING, bin_reset=TEST_BIN_RESET, failed_grasps=TEST_FAILED_GRASPS)
    p.add_argument("--out", help="where to keep the test log (default: a temporary directory)")


def settings_from_args(args: argparse.Namespace):
    """The ``RunSettings`` of the options given; the others take their defaults."""
    from tossingbot.loop.settings import RunSettings

    return dataclass_from_args(RunSettings, args)


def checkpoint_to_load(args: argparse.Namespace, method: str) -> str | None:
    """--checkpoint, else the shipped weights for ``method`` unless --from-scratch (or --resume: the run's own
    checkpoint): ``tossingbot.learning.pretrained.weights_to_load``."""
    from tossingbot.learning.pretrained import weights_to_load

    return weights_to_load(method, args.checkpoint, bool(args.from_scratch), bool(getattr(args, "resume", None)))


MOVABLE_FILES = {"cell": "--cell", "stats": "--stats", "calibration": "--calibration"}
# the supervision, throw exploration, learning rates, bin-reset rules and grasp height a continued run may change
# (an ablation arm from the same weights); the network, the method, the objects and the seed stay the file's
RELABEL_SETTINGS = ("grasp_label", "explored_miss_label", "throw_loss", "off_box_label", "grasp_condition",
                    "landing_estimate", "huber_delta", "lr", "throw_lr", "throw_priority", "bin_reset",
                    "reset_below_probability", "min_grasp_height", "finger_landing", "still_scene",
                    "failed_grasps", "throw_exploration")


def relabelled(settings, args: argparse.Namespace) -> tuple[object, dict]:
    """``settings`` (a continued run's) with the supervision options (``RELABEL_SETTINGS``) given on the command
    line (an option left out is absent from ``args``: ``add_dataclass_options``); returns (the settings,
    {name: [recorded, new]} of those changed)."""
    from dataclasses import replace

    given = {k: getattr(args, k) for k in RELABEL_SETTINGS
             if hasattr(args, k) and getattr(args, k) != getattr(settings, k)}
    changed = {k: [getattr(settings, k), v] for k, v in given.items()}
    return replace(settings, **given), changed


def moved_files(settings, args: argparse.Namespace, where: str):
    """``settings`` (a continued run's, from ``where``) with the files it names that were given again on the
    command line (``MOVABLE_FILES``: a run continued on another machine finds its cell, statistics and calibration
    elsewhere); a named file that is not there, and not given, is an error naming the option that replaces it."""
    from dataclasses import replace

    given = {name: getattr(args, name) for name in MOVABLE_FILES if hasattr(args, name)}
    settings = replace(settings, **given)
    missing = [(name, flag, getattr(settings, name)) for name, flag in MOVABLE_FILES.items()
               if getattr(settings, name) is not None and not Path(getattr(settings, name)).exists()]
    if missing:  # every one at once: a run moved to another machine usually lacks them all
        raise ConfigError(f"{where} trained with " + "; ".join(
            f"{name} {path}, which is not there (give the same file's new place with {flag} PATH)"
            for name, flag, path in missing))
    return settings


def check_run_cell(settings) -> None:
    """Refuse a cell that cannot work (``tossingbot.cell.validation.check_cell``: reach, overlaps, the cameras'
    views; and the side camera's view where a calibration file puts it) before anything is built or moves;
    ``CellError`` names each problem."""
    from tossingbot.cell.config import load_cell
    from tossingbot.cell.drivers import cell_io_driver
    from tossingbot.cell.validation import check_cell

    cell = load_cell(settings.cell)
    check_cell(cell, simulated=cell_io_driver(settings.driver).simulated)
    if settings.calibration:  # the heightmaps are built with the calibrated pose, not the cell file's
        from calibration.calibration_file import CameraCalibration
        from tossingbot.cell.validation import check_calibrated_side

        check_calibrated_side(cell, CameraCalibration.load(settings.calibration), settings.calibration)


def cmd_run(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from tossingbot.analysis.summary import success_lines, summarize
    from tossingbot.loop.run import run
    from tossingbot.loop.settings import load_settings

    settings = settings_from_args(args)
    out = Path(args.resume or args.out)
    checkpoint = checkpoint_to_load(args, settings.method)
    if args.continue_from:
        if args.resume or args.checkpoint or args.from_scratch:
            raise ConfigError("--continue-from excludes --resume, --checkpoint and --from-scratch")
        from tossingbot.learning.checkpoint_file import load_checkpoint
        from tossingbot.loop.settings import settings_of_checkpoint

        checkpoint = args.continue_from
        settings = moved_files(settings_of_checkpoint(load_checkpoint(checkpoint), checkpoint), args, checkpoint)
        settings, changed = relabelled(settings, args)
        print(f"continuing from {checkpoint} with the settings it records (its method {settings.method}, seed "
              f"{settings.seed}, objects {' '.join(settings.objects)})"
              + "".join(f"; {k} {old} -> {new}" for k, (old, new) in changed.items())
              + f"; setting options other than {', '.join(MOVABLE_FILES.values())} and the supervision options "
              f"({', '.join(RELABEL_SETTINGS)}) are not used", file=sys.stderr)
    check_run_cell(load_settings(out) if args.resume else settings)
    records = run(settings, args.steps, out, checkpoint=checkpoint, resume=bool(args.resume), video=args.video,
                  continue_run=bool(args.continue_from), actors=args.actors, ray_address=args.ray,
                  changed_settings=changed if args.continue_from else None, snapshot_every=args.snapshot_every)
    summary = summarize([r if isinstance(r, dict) else asdict(r) for r in records])
    print(f"{len(records)} steps: grasp success {summary['grasp_success']:.0%}, throw success "
          f"{summary['throw_success']:.0%}; log {out / 'steps.jsonl'}, checkpoint {out / 'checkpoint.pt'}, "
          f"plots {out / 'plots'}")
    if summary["throw_success_truth"] is not None:
        for line in success_lines(summary):
            print(f"  {line}")
    as_dicts = [r for r in records if isinstance(r, dict) and "actor" in r]
    if as_dicts:
        from tossingbot.loop.actors import summarize_actors

        summary["actors"] = summarize_actors(as_dicts)
        for a, d in summary["actors"].items():
            stale = d["mean_staleness_updates"]
            print(f"  actor {a}: {d['steps']} steps, samples {'-' if stale is None else f'{stale:.1f}'} updates stale "
                  f"on average")
    write_json(args.json, summary)
    return 0


def eval_records(args: argparse.Namespace):
    """Run the loop in test mode with the options of ``add_eval_options``: (the step records as dicts, the
    directory of the log, the settings, the weights file tested or None for a fresh network)."""
    import tempfile
    from dataclasses import asdict

    from tossingbot.loop.run import run
    from tossingbot.loop.settings import eval_settings

    settings = settings_from_args(args)
    check_run_cell(settings)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="tossingbot-eval-"))
    weights = checkpoint_to_load(args, settings.method)
    records = run(eval_settings(settings), args.steps, out, checkpoint=weights)
    return [asdict(r) for r in records], out, settings, weights


# the settings that decide which grasps a test offers and when it refills the bin: eval prints them and its JSON
# records them
TEST_RULES = ("finger_landing", "bin_reset", "reset_below_probability", "still_scene", "failed_grasps",
              "min_grasp_height")


def eval_rules(settings) -> dict:
    """The ``TEST_RULES`` settings of a test's ``RunSettings``, by name, as eval and bench mpph record them."""
    return {k: getattr(settings, k) for k in TEST_RULES}


def cmd_eval(args: argparse.Namespace) -> int:
    import torch

    from drivers.pybullet.bin import AIM_RADIUS
    from tossingbot.analysis.summary import success_lines, summarize

    records, out, settings, weights = eval_records(args)
    s = summarize(records)
    truth = s["throw_success_truth"] is not None
    arithmetic = ", ".join(s["precisions"] or ["precision not logged"])
    print(f"eval ({settings.method}, objects {' '.join(settings.objects)}, cell {settings.cell}, {s['steps']} test "
          f"steps, {arithmetic}, no exploration, " + ("learning online, the weights put back at each refill)"
                                                     if settings.test_learning == "online" else "no training)"))
    rules = eval_rules(settings)
    print("  rules: " + ", ".join(f"{k} {v}" for k, v in rules.items()))
    print(f"  {'object':14s} {'grasps':>7s} {'grasping %':>11s} {'throws':>7s} {'throwing %':>11s}"
          + (f" {'truth %':>8s} {'dropped':>8s}" if truth else ""))
    for name, r in s["per_object"].items():
        dropped = "-" if r.get("dropped") is None else str(r["dropped"])
        print(f"  {name:14s} {r.get('grasps', '-'):>7} {percent(r.get('grasp_success')):>11s} {r['throws']:7d} "
              f"{percent(r['throw_success']):>11s}"
              + (f" {percent(r['throw_success_truth']):>8s} {dropped:>8s}" if truth else ""))
    if truth and any(r.get("dropped") for r in s["per_object"].values()):
        print("  dropped: throws whose object never came down through the boxes' top height after the open command "
              "(out of the fingers in the swing)")
    if s.get("grasps_at_no_object"):
        print(f"  {s['grasps_at_no_object']} grasps went for no object (none within "
              f"{100 * AIM_RADIUS:.0f} cm of the grasp point)")
    print(f"  {'all':14s} grasping {100 * s['grasp_success']:.1f} %, throwing {100 * s['throw_success']:.1f} % "
          f"(of steps); throwing given a grasp {100 * (s['throw_success_given_grasp'] or 0):.1f} %"
          + (f" (truth: {100 * s['throw_success_truth']:.1f} %, given a grasp "
             f"{100 * (s['throw_success_truth_given_grasp'] or 0):.1f} %)" if truth else ""))
    if truth:
        for line in success_lines(s):
            print(f"  {line}")
    print(f"  log {out / 'steps.jsonl'}")
    # the same weights and seed choose other grasps in other arithmetic (docs/RESULTS.md): say which CPU path ran
    s["cpu_capability"], s["torch"] = torch.backends.cpu.get_cpu_capability(), torch.__version__
    # which weights: the file (None: a fresh network) and the SGD updates its network had
    s["checkpoint"] = None if weights is None else str(weights)
    s["checkpoint_train_steps"] = (records[0].get("learner") or {}).get("train_steps") if records else None
    if weights is not None:  # weights that are the mean of a run's snapshots (average-weights) say which
        from tossingbot.learning.checkpoint_file import load_checkpoint

        averaged = load_checkpoint(weights).get("averaged_from")
        if averaged:
            s["checkpoint_averaged_from"] = averaged
    s["rules"] = rules  # the test's grasp and refill rules (test mode's defaults changed on 2026-12-24)
    write_json(args.json, s)
    return 0


def _run_options(p: argparse.ArgumentParser) -> None:
    add_run_options(p, steps=1000, training=True)
    add_json_option(p)
    p.add_argument("--out", default="runs/latest", help="run directory (default runs/latest)")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its last checkpoint")
    p.add_argument("--continue-from", metavar="WEIGHTS", dest="continue_from",
                   help="continue a run whose directory is lost from its checkpoint.pt or exported weights, into "
                        "--out: the settings, network, optimiser (if the file has it) and step count (the epsilon "
                        "schedule goes on) from the file, a fresh replay buffer (--out/continued_from.json says so); "
                        "supervision, learning-rate and bin-reset options given (--off-box-label, --throw-loss, "
                        "--bin-reset, ...) change the recorded ones, for an ablation arm from the same weights")
    p.add_argument("--actors", type=int, metavar="N",
                   help="simulated cells, each in its own process, feeding the one learner (default 1: the loop "
                        "in this process; on --resume, as many as the run had; another N continues it)")
    p.add_argument("--ray", metavar="ADDRESS",
                   help="place the actors and the learner on a Ray cluster (pip install '.[distributed]'): auto "
                        "(the cluster `ray start` began here), HOST:PORT of its head, or local (one started for the "
                        "run); the learner on this node, on its GPU with --device cuda")
    p.add_argument("--video", metavar="FILE.mp4", help="record the simulated cell to this MP4 (slows the run)")
    p.add_argument("--snapshot-every", type=non_negative_int, default=0, metavar="N", dest="snapshot_every",
                   help="keep the weights every N steps in DIR/snapshots/weights_<step>.pt (exported, no optimiser), "
                        "for `tossingbot average-weights`; counted from where the run starts or resumes (default "
                        "0: none). Not a setting of the run: a resume may give another N")


def _eval_options(p: argparse.ArgumentParser) -> None:
    add_eval_options(p, steps=300)
    add_json_option(p)


def add_run_commands(sub) -> None:
    sub.add_parser("run", help="the main job: learn to grasp and throw by trial and error (simulator)",
                   description="Algorithm 1: capture, infer, grasp, throw, track the landing, store, train "
                               "(in parallel). Writes steps.jsonl, checkpoint.pt, replay/ and plots/ to --out.",
                   options=_run_options).set_defaults(func=cmd_run)
    sub.add_parser("eval", help="test mode (no exploration, no background training): grasp and throw success per "
                                "object",
                   description="Runs the loop in test mode and prints the paper's table for the run.",
                   options=_eval_options).set_defaults(func=cmd_eval)
