"""``python -m drivers.ursim --robot-factory module:function --host 127.0.0.2``: the emulator, in the foreground.

The backing robot (the ``drivers.pybullet.SimRobot`` API) comes from the caller: ``--robot-factory
module:function`` names a function called as ``factory(cell_path=..., seed=...)`` (``--cell``, ``--seed``);
the drivers know no application, so there is no default (the application passes its own, e.g.
``tossingbot.cell.sim_spec:build_sim_robot``). ``main(argv, robot_factory=f)`` takes the callable instead.

Prints ``ursim ready <host>`` once every port listens; Ctrl-C or SIGTERM stops it. When the backing robot's
cell has cameras, the sim service (``sim_service``) listens on ``--sim-port`` too.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Callable

from drivers.ursim.sim_service import DEFAULT_SIM_PORT


def _factory(spec: str) -> Callable:
    module, _, name = spec.partition(":")
    if not module or not name:
        raise SystemExit(f"--robot-factory must be module:function, got {spec!r}")
    try:
        f = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as e:
        raise SystemExit(f"--robot-factory {spec!r}: {e}") from None
    if not callable(f):
        raise SystemExit(f"--robot-factory {spec!r} is a {type(f).__name__}, not a function")
    return f


def main(argv: list[str] | None = None, robot_factory: Callable | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``) and serve until stopped. ``robot_factory``: the backing robot's
    factory (called with ``cell_path`` and ``seed``); without it ``--robot-factory`` is required."""
    ap = argparse.ArgumentParser(prog="python -m drivers.ursim", description=__doc__.split("\n\n")[0])
    ap.add_argument("--host", default="127.0.0.2", help="address to listen on (default 127.0.0.2)")
    ap.add_argument("--rtde-port", type=int, default=30004)
    ap.add_argument("--dashboard-port", type=int, default=29999)
    ap.add_argument("--script-port", type=int, default=30003, help="30003 also opens 30001 and 30002")
    ap.add_argument("--sim-port", type=int, default=DEFAULT_SIM_PORT,
                    help=f"the emulator-only sim service (camera frames, bin refills, truth) when the backing cell "
                         f"has cameras (default {DEFAULT_SIM_PORT}; 0: off)")
    ap.add_argument("--cell", default=None, help="cell TOML file, the factory's cell_path (default: the factory's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--robot-factory", required=robot_factory is None, metavar="MODULE:FUNCTION",
                    help="function building the backing robot, called with cell_path and seed (e.g. "
                         "tossingbot.cell.sim_spec:build_sim_robot)")
    ap.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    args = ap.parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr, format="ursim %(levelname)s %(name)s: %(message)s")

    from drivers.ursim import serve

    factory = _factory(args.robot_factory) if args.robot_factory else robot_factory
    robot = factory(cell_path=args.cell, seed=args.seed)
    try:
        serve(robot, args.host, rtde_port=args.rtde_port, dashboard_port=args.dashboard_port,
              script_port=args.script_port, sim_port=args.sim_port or None,
              ready=lambda: print(f"ursim ready {args.host}", flush=True))
    except OSError as e:  # the address is not this machine's, or a port is taken
        raise SystemExit(f"python -m drivers.ursim: error: {e}") from None
    return 0


if __name__ == "__main__":
    sys.exit(main())
