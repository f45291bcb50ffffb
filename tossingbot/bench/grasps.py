"""``tossingbot bench grasps``: how often a scripted top-down grasp of an isolated object holds through the lift,
per object, over seeded trials (each trial a fresh cell and a fresh object pose). The grasp goes across the
object's long axis, at its centre of mass or a given distance along that axis from it, and at the centre of
mass's height or at the height the loop's rule gives there (``grasp_height``: the surface under the point less
the grasp depth, no lower than a floor clearance), so that clearances can be compared side by side."""

from __future__ import annotations

import argparse
import time

import numpy as np

from drivers.pybullet.cell import SimCell
from drivers.pybullet.objects import resolve_objects
from tossingbot.bench import check_count, check_length
from tossingbot.bench.single_throw import check_offset, place_and_grasp
from tossingbot.cell.arm import cell_arm
from tossingbot.cell.config import Cell, load_cell
from tossingbot.cell.sim_spec import sim_spec
from tossingbot.loop.config import LoopConfig, check_min_grasp_height

HOLD_TIME = 0.3  # s the lifted object is held: a slipping grasp drops it
LIFTED = 0.05  # m: held means the object's centre of mass rose at least this far


def grasp_trial(cell: Cell, object_name: str, seed: int, approach_speed: float = LoopConfig.approach_speed,
                offset: float = 0.0, min_grasp_height: float | None = None) -> dict:
    """One isolated grasp and lift (``single_throw.place_and_grasp``: ``offset`` m along the object's long axis
    from its centre of mass; at the centre of mass's height, or at the loop's with the floor clearance
    ``min_grasp_height``, m). Returns {"held", "protective_stop", "z"}: held if the object is still in the closed
    fingers and lifted after the hold; z the grasp point above the floor (m)."""
    arm = cell_arm(cell)
    with SimCell(sim_spec(cell, seed)) as sim:
        body, com, x = place_and_grasp(sim, cell, arm, object_name, approach_speed, offset, min_grasp_height)
        sim.robot.wait(HOLD_TIME)
        lifted = sim.object_pose(body)[0][2] > com[2] + LIFTED
        held = bool(sim.gripper.is_holding() and sim.in_contact_with_gripper(body) and lifted)
        return {"held": held, "protective_stop": bool(sim.robot.isProtectiveStopped()),
                "z": float(x[2] - cell.workspace.z_bottom)}


def bench_grasps(cell: Cell, objects: list[str], trials: int = 20, seed: int = 0,
                 approach_speed: float = LoopConfig.approach_speed, offsets: tuple[float, ...] = (0.0,),
                 min_grasp_heights: tuple[float | None, ...] = (None,)) -> dict:
    """Each object x offset (m) x grasp height (None: the centre of mass's; a number: the loop's rule with that
    floor clearance, m) over ``trials`` seeds (the same poses for every case of an object)."""
    check_count("--trials", trials)
    check_length("--approach-speed", approach_speed, positive=True)
    for o in offsets:
        check_offset(o, "--offsets")
    for h in min_grasp_heights:
        if h is not None:
            check_min_grasp_height(h, "--min-grasp-heights")
    out = {"bench": "grasps", "trials": trials, "seed": seed, "cell": str(cell.path), "approach_speed": approach_speed,
           "grasp_depth": LoopConfig.grasp_depth, "objects": {}, "cases": []}
    for name in objects:
        for offset in offsets:
            for h in min_grasp_heights:
                t0 = time.perf_counter()
                res = [grasp_trial(cell, name, seed + i, approach_speed, offset, h) for i in range(trials)]
                held = sum(r["held"] for r in res)
                case = {"object": name, "offset": offset, "height": "com" if h is None else "loop",
                        "min_grasp_height": h, "held": int(held), "rate": held / trials,
                        "protective_stops": int(sum(r["protective_stop"] for r in res)),
                        "grasp_z_median": float(np.median([r["z"] for r in res])),
                        "wall_s_per_trial": (time.perf_counter() - t0) / trials}
                out["cases"].append(case)
                if offset == 0.0 and h is None:  # the centre-of-mass figure of earlier reports
                    out["objects"][name] = {k: case[k] for k in ("held", "rate", "wall_s_per_trial")}
    return out


def print_report(rep: dict) -> None:
    print(f"bench grasps: {rep['trials']} seeded trials per case (seeds {rep['seed']}..), grasp depth "
          f"{rep['grasp_depth']} m below the surface")
    for c in rep["cases"]:
        height = "at the centre of mass's height" if c["height"] == "com" else \
            f"loop height, fingertips >= {100 * c['min_grasp_height']:.1f} cm"
        print(f"  {c['object']:12s} {100 * c['offset']:+5.1f} cm along, {height:38s} held {c['held']:3d}/"
              f"{rep['trials']} ({c['rate']:.0%}), grasp point {100 * c['grasp_z_median']:.1f} cm up (median), "
              f"{c['protective_stops']} protective stops, {c['wall_s_per_trial']:.2f} s per trial")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--objects", nargs="+", default=["seen"], help="object names, sets or URDF paths")
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--approach-speed", type=float, default=LoopConfig.approach_speed, metavar="M/S",
                   help="TCP speed at which the grasp enters its descent (default {default}: the loop's; 0: stopping "
                        "above it first, as before 2026-12-19)".replace("{default}", str(LoopConfig.approach_speed)))
    p.add_argument("--offsets", type=float, nargs="+", default=[0.0], metavar="M",
                   help="grasp points this far along the object's long axis from its centre of mass, m (default 0)")
    p.add_argument("--min-grasp-heights", type=float, nargs="+", metavar="M",
                   help="grasp at the loop's height (the surface below less " + str(LoopConfig.grasp_depth)
                        + " m) with each of these fingertip clearances above the floor, m, side by side (default: "
                        "at the centre of mass's height)")


def run_from_args(args: argparse.Namespace) -> dict:
    heights = tuple(args.min_grasp_heights) if args.min_grasp_heights else (None,)
    return bench_grasps(load_cell(args.cell), resolve_objects(args.objects), trials=args.trials, seed=args.seed,
                        approach_speed=args.approach_speed, offsets=tuple(args.offsets), min_grasp_heights=heights)
