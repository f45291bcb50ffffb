"""The benchmarks behind ``tossingbot bench NAME``: one ``Bench`` entry each in ``BENCHES``.

A bench is a module that defines

- ``add_arguments(parser)``: its own options (an ``argparse.ArgumentParser``);
- ``run_from_args(args) -> dict``: the bench, run from the parsed options; returns the JSON-ready report;
- ``print_report(report)``: the report's figures, for people;

and an entry here naming it. The command line (``tossingbot.cli.bench_commands``) adds what benches share:
``--json PATH`` (the report is written there) to every bench, and ``--seed`` (default 0) and ``--cell`` (default
configs/sim.toml) to those whose entry's ``shared`` names them; it runs the bench, prints the report and writes the
JSON. A bench's module is imported only when that bench is chosen (or its ``--help`` is shown).
"""

from __future__ import annotations

import argparse
import importlib
from dataclasses import dataclass
from types import ModuleType

SHARED_OPTIONS = ("seed", "cell")  # what a Bench's ``shared`` may name


@dataclass(frozen=True)
class Bench:
    """One ``tossingbot bench NAME``.

    Attributes:
        name: the subcommand.
        help: its one line in ``tossingbot bench --help``.
        module: the module that defines ``add_arguments``, ``run_from_args`` and ``print_report``.
        shared: the shared options it takes, of ``SHARED_OPTIONS`` (``--json PATH`` it always takes).
        description: the text of its own ``--help`` (None: none).
    """

    name: str
    help: str
    module: str
    shared: tuple[str, ...] = SHARED_OPTIONS
    description: str | None = None

    def __post_init__(self) -> None:
        unknown = [s for s in self.shared if s not in SHARED_OPTIONS]
        if unknown:
            raise ValueError(f"bench {self.name!r}: shared options {unknown} are not among {SHARED_OPTIONS}")

    def _functions(self) -> ModuleType:
        return importlib.import_module(self.module)

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        self._functions().add_arguments(parser)

    def run_from_args(self, args: argparse.Namespace) -> dict:
        return self._functions().run_from_args(args)

    def print_report(self, report: dict) -> None:
        self._functions().print_report(report)


BENCHES: dict[str, Bench] = {b.name: b for b in (
    Bench("planners", "Ruckig vs TOPP-RA throw planning over random targets and start states",
          "tossingbot.bench.planners"),
    Bench("grasps", "scripted grasps of isolated objects (at or along from the centre of mass, at its height or "
                    "the loop's): how often they hold the lift",
          "tossingbot.bench.grasps"),
    Bench("mpph", "mean picks per hour from robot time, with the per-phase cycle breakdown", "tossingbot.bench.mpph",
          shared=()),  # the run options bring their own --cell and --seed
    Bench("inference", "one 16-rotation forward pass: batched vs a per-rotation loop", "tossingbot.bench.inference",
          shared=()),
    Bench("throws", "scripted physics-only throws of isolated objects into every box", "tossingbot.bench.throws"),
    Bench("landing", "landing tracking (overhead camera) vs simulator truth over scripted throws",
          "tossingbot.bench.landing"),
    Bench("control", "servo-loop jitter against the UR emulator; simulator real-time factor",
          "tossingbot.bench.control", shared=("cell",)),
    Bench("loop", "the training loop's wall time per step and where it goes, against a baseline in the same run",
          "tossingbot.bench.loop"),
    Bench("actors", "training steps per hour, updates per step and sample staleness against the number of actors",
          "tossingbot.bench.actors"),
)}
