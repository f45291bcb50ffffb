"""The ``tossingbot`` command line. Every subcommand has ``--help``; those that report figures take ``--json``.

The commands live by concern: ``run_commands`` (run, eval), ``tools`` (plan-throw, throw, ursim,
record-heightmap-stats, export-weights, average-weights), ``analysis_commands`` (plot, progress, throw-labels,
grasp-histograms),
``bench_commands`` (every ``bench NAME`` of ``tossingbot.bench.registry``) and ``calibrate``.
"""

from __future__ import annotations

import argparse
import sys

from drivers.interface import DriverError
from planning.errors import PlanningError
from tossingbot.cell.config import ConfigError
from tossingbot.cli.analysis_commands import add_analysis_commands
from tossingbot.cli.bench_commands import add_bench_commands
from tossingbot.cli.calibrate import add_calibrate_command
from tossingbot.cli.options import CommandParser, check_output_file
from tossingbot.cli.run_commands import add_run_commands
from tossingbot.cli.tools import add_tool_commands


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="tossingbot", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=CommandParser)
    add_run_commands(sub)
    add_tool_commands(sub)
    add_analysis_commands(sub)
    add_bench_commands(sub)
    add_calibrate_command(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        check_output_file(getattr(args, "json", None))  # before anything runs: a report never replaces a run's file
        return args.func(args)
    except (PlanningError, ConfigError, DriverError, FileNotFoundError, ValueError) as e:  # bad input: no traceback
        print(f"tossingbot {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
