"""``tossingbot bench throws``: the scripted physics-only throw of ``tossingbot throw`` into every box.

Per box: landed in it or not, horizontal landing error, measured release position/velocity error,
and when the object left the fingers relative to the release tick. One seed, one fresh cell per throw.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from drivers.pybullet.objects import resolve_objects
from planning.throw import BACKENDS
from tossingbot.bench.single_throw import run_single_throw
from tossingbot.cell.config import Cell, load_cell


def bench_throws(cell: Cell, objects: list[str], seed: int = 0, backend: str = "ruckig") -> dict:
    out = {"bench": "throws", "seed": seed, "backend": backend, "cell": str(cell.path), "objects": {}}
    for name in objects:
        t0 = time.perf_counter()
        rows = [run_single_throw(cell, name, k, seed=seed, backend=backend).to_dict()
                for k in range(len(cell.boxes.targets))]
        ok = [r["success"] for r in rows]
        err = [r["landing_error"] for r in rows if r["landing_error"] is not None]
        out["objects"][name] = {
            "hits": int(sum(ok)), "boxes": len(rows),
            "landing_error_median_m": float(np.median(err)) if err else None,
            "landing_error_max_m": float(np.max(err)) if err else None,
            "release_position_error_max_m": max(r["release_position_error"] or 0 for r in rows),
            "release_velocity_error_max": max(r["release_velocity_error"] or 0 for r in rows),
            "wall_s_per_throw": (time.perf_counter() - t0) / len(rows),
            "throws": rows,
        }
    return out


def print_report(rep: dict) -> None:
    print(f"bench throws: scripted centre-of-mass grasp + physics-only throw into every box (seed {rep['seed']}, "
          f"{rep['backend']})")
    for name, r in rep["objects"].items():
        print(f"  {name:12s} {r['hits']:2d}/{r['boxes']} in the commanded box; landing error median "
              f"{r['landing_error_median_m'] * 100:.1f} cm, max {r['landing_error_max_m'] * 100:.1f} cm; "
              f"release error max {r['release_position_error_max_m'] * 1e3:.1f} mm / "
              f"{r['release_velocity_error_max']:.1%}")
        for t in r["throws"]:
            e = "-" if t["landing_error"] is None else f"{t['landing_error'] * 100:5.1f} cm"
            print(f"      box {t['box']:2d}: landed in {t['landed_box']!s:>4}  error {e}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--objects", nargs="+", default=["ball"], help="object names, sets or URDF paths")
    p.add_argument("--backend", choices=BACKENDS, default="ruckig")


def run_from_args(args: argparse.Namespace) -> dict:
    return bench_throws(load_cell(args.cell), resolve_objects(args.objects), seed=args.seed, backend=args.backend)
