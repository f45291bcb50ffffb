"""``tossingbot bench throws``: the scripted physics-only throw of ``tossingbot throw`` into every box.

Per box: landed in it or not, horizontal landing error, measured release position/velocity error,
when the object left the fingers relative to the release tick, and how far it turned in the fingers before
the open command. One seed, one fresh cell per throw; ``--offsets`` grasps each object that far along its long
axis from its centre of mass too (a case per object and offset: ``objects["hammer@-0.040"]``; 0 keeps the
object's name).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from drivers.pybullet.objects import resolve_objects
from planning.throw import BACKENDS
from tossingbot.bench.single_throw import check_offset, run_single_throw
from tossingbot.cell.config import Cell, load_cell


def case_name(name: str, offset: float) -> str:
    """The key of an object grasped ``offset`` m from its centre of mass in ``bench_throws``' ``objects``."""
    return name if offset == 0 else f"{name}@{offset:+.3f}"


def bench_throws(cell: Cell, objects: list[str], seed: int = 0, backend: str = "ruckig",
                 offsets: tuple[float, ...] = (0.0,)) -> dict:
    for o in offsets:
        check_offset(o, "--offsets")
    out = {"bench": "throws", "seed": seed, "backend": backend, "cell": str(cell.path), "offsets": list(offsets),
           "objects": {}}
    for name, offset in ((n, o) for n in objects for o in offsets):
        t0 = time.perf_counter()
        rows = [run_single_throw(cell, name, k, seed=seed, backend=backend, offset=offset).to_dict()
                for k in range(len(cell.boxes.targets))]
        ok = [r["success"] for r in rows]
        err = [r["landing_error"] for r in rows if r["landing_error"] is not None]
        turn = [r["in_hand_turn"] for r in rows if r["in_hand_turn"] is not None]
        out["objects"][case_name(name, offset)] = {
            "object": name, "offset_m": float(offset),
            "hits": int(sum(ok)), "boxes": len(rows),
            "in_hand_turn_median_deg": float(np.median(turn)) if turn else None,
            "in_hand_turn_max_deg": float(np.max(turn)) if turn else None,
            "lost_before_open": int(sum(r["lost_before_open"] for r in rows)),
            "landing_error_median_m": float(np.median(err)) if err else None,
            "landing_error_max_m": float(np.max(err)) if err else None,
            "release_position_error_max_m": max(r["release_position_error"] or 0 for r in rows),
            "release_velocity_error_max": max(r["release_velocity_error"] or 0 for r in rows),
            "wall_s_per_throw": (time.perf_counter() - t0) / len(rows),
            "throws": rows,
        }
    return out


def print_report(rep: dict) -> None:
    print(f"bench throws: scripted grasp + physics-only throw into every box (seed {rep['seed']}, "
          f"{rep['backend']}; offsets from the centre of mass {rep.get('offsets', [0.0])} m)")
    for name, r in rep["objects"].items():
        err = "-" if r["landing_error_median_m"] is None else (
            f"{r['landing_error_median_m'] * 100:.1f} cm, max {r['landing_error_max_m'] * 100:.1f} cm")
        turn = "" if r.get("in_hand_turn_median_deg") is None else (
            f"; turned in the fingers {r['in_hand_turn_median_deg']:.1f} deg median, "
            f"{r['in_hand_turn_max_deg']:.1f} max, slipped out before the open command {r['lost_before_open']}")
        print(f"  {name:16s} {r['hits']:2d}/{r['boxes']} in the commanded box; landing error median {err}; "
              f"release error max {r['release_position_error_max_m'] * 1e3:.1f} mm / "
              f"{r['release_velocity_error_max']:.1%}{turn}")
        for t in r["throws"]:
            e = "-" if t["landing_error"] is None else f"{t['landing_error'] * 100:5.1f} cm"
            print(f"      box {t['box']:2d}: landed in {t['landed_box']!s:>4}  error {e}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--objects", nargs="+", default=["ball"], help="object names, sets or URDF paths")
    p.add_argument("--backend", choices=BACKENDS, default="ruckig")
    p.add_argument("--offsets", nargs="+", type=float, default=[0.0], metavar="M",
                   help="grasp each object M metres along its long axis from its centre of mass (default 0; "
                        "at the loop's grasp height when not 0)")


def run_from_args(args: argparse.Namespace) -> dict:
    return bench_throws(load_cell(args.cell), resolve_objects(args.objects), seed=args.seed, backend=args.backend,
                        offsets=tuple(args.offsets))
