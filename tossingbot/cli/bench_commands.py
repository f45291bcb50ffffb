"""``tossingbot bench NAME``: one subcommand per entry of ``tossingbot.bench.registry.BENCHES``.

Written once here for every bench: the shared options (``--seed``, ``--cell``, ``--json PATH``), running it,
printing its report and writing the report to ``--json``.
"""

from __future__ import annotations

import argparse
from functools import partial

from tossingbot.bench.registry import BENCHES, Bench
from tossingbot.cell.config import DEFAULT_CELL
from tossingbot.cli.options import add_json_option, seed_int, write_json


def _bench_options(bench: Bench, p: argparse.ArgumentParser) -> None:
    bench.add_arguments(p)
    if "seed" in bench.shared:
        p.add_argument("--seed", type=seed_int, default=0)
    if "cell" in bench.shared:
        p.add_argument("--cell", default=str(DEFAULT_CELL))
    add_json_option(p)


def cmd_bench(bench: Bench, args: argparse.Namespace) -> int:
    report = bench.run_from_args(args)
    bench.print_report(report)
    write_json(args.json, report)
    return 0


def add_bench_commands(sub) -> None:
    b = sub.add_parser("bench", help="benchmarks (they print figures and write JSON)")
    benches = b.add_subparsers(dest="bench", required=True, metavar="BENCH")
    for bench in BENCHES.values():
        benches.add_parser(bench.name, help=bench.help, description=bench.description,
                           options=partial(_bench_options, bench)).set_defaults(func=partial(cmd_bench, bench))
