"""``tossingbot bench grasps``: how often a scripted centre-of-mass grasp of an isolated object holds
through the lift, per object, over seeded trials (each trial a fresh cell and a fresh object pose)."""

from __future__ import annotations

import argparse
import time

import numpy as np

from drivers.pybullet.cell import SimCell
from drivers.pybullet.objects import resolve_objects
from tossingbot.bench import check_count, check_length
from tossingbot.bench.single_throw import place_and_grasp
from tossingbot.cell.arm import cell_arm
from tossingbot.cell.config import Cell, load_cell
from tossingbot.cell.sim_spec import sim_spec
from tossingbot.loop.config import LoopConfig


def grasp_trial(cell: Cell, object_name: str, seed: int, approach_speed: float = LoopConfig.approach_speed) -> bool:
    """One isolated centre-of-mass grasp and lift (entering the descent at ``approach_speed``, m/s); True if the
    object is still held after the lift."""
    arm = cell_arm(cell)
    with SimCell(sim_spec(cell, seed)) as sim:
        body, com = place_and_grasp(sim, cell, arm, object_name, approach_speed)
        sim.robot.wait(0.3)  # hold the lifted object a moment: a slipping grasp drops it
        lifted = sim.object_pose(body)[0][2] > com[2] + 0.05
        return bool(sim.gripper.is_holding() and sim.in_contact_with_gripper(body) and lifted)


def bench_grasps(cell: Cell, objects: list[str], trials: int = 20, seed: int = 0,
                 approach_speed: float = LoopConfig.approach_speed) -> dict:
    check_count("--trials", trials)
    check_length("--approach-speed", approach_speed, positive=True)
    out = {"bench": "grasps", "trials": trials, "seed": seed, "cell": str(cell.path), "approach_speed": approach_speed,
           "objects": {}}
    for name in objects:
        t0 = time.perf_counter()
        ok = [grasp_trial(cell, name, seed + i, approach_speed) for i in range(trials)]
        out["objects"][name] = {"held": int(sum(ok)), "rate": float(np.mean(ok)),
                                "wall_s_per_trial": (time.perf_counter() - t0) / trials}
    return out


def print_report(rep: dict) -> None:
    print(f"bench grasps: {rep['trials']} seeded trials per object (seeds {rep['seed']}..)")
    for name, r in rep["objects"].items():
        print(f"  {name:12s} held through the lift {r['held']:3d}/{rep['trials']}  ({r['rate']:.0%}), "
              f"{r['wall_s_per_trial']:.2f} s per trial")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--objects", nargs="+", default=["seen"], help="object names, sets or URDF paths")
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--approach-speed", type=float, default=LoopConfig.approach_speed, metavar="M/S",
                   help="TCP speed at which the grasp enters its descent (default {default}: the loop's; 0: stopping "
                        "above it first, as before 2026-12-19)".replace("{default}", str(LoopConfig.approach_speed)))


def run_from_args(args: argparse.Namespace) -> dict:
    return bench_grasps(load_cell(args.cell), resolve_objects(args.objects), trials=args.trials, seed=args.seed,
                        approach_speed=args.approach_speed)
