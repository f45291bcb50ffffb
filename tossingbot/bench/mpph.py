"""``tossingbot bench mpph``: mean picks per hour as the paper defines it (Sec. VII-C).

A pick is a successful grasp followed by an accurate throw (the object lands in its target box). Time is
robot time: every motion as executed on the (simulated) robot's clock, gripper actuation, waiting for the
landing, protective-stop recoveries, plus the perception and inference latency the robot waits for
(measured on this machine's wall clock, since it is not hidden behind motion in this loop). Wall-clock
steps per hour on this machine are reported separately (the simulator runs faster than real time).
"""

from __future__ import annotations

import argparse

import numpy as np


def mpph_from_records(records: list[dict]) -> dict:
    n = len(records)
    if n == 0:
        raise ValueError("no steps to measure")
    robot = np.array([r["robot_time"].get("total", 0.0) for r in records])
    perception = np.array([r["robot_time"].get("perception_wall", 0.0) for r in records])
    cycle = robot + perception
    grasps = sum(r["grasp_success"] for r in records)
    picks = sum(r["grasp_success"] and r["throw_success"] for r in records)
    hours = cycle.sum() / 3600.0
    phases = {}
    for key in ("grasp", "throw", "return", "landing_wait"):
        vals = [r["robot_time"][key] for r in records if key in r["robot_time"]]
        phases[key] = {"mean_s": float(np.mean(vals)) if vals else 0.0, "count": len(vals)}
    phases["perception_and_inference_wall"] = {"mean_s": float(perception.mean()), "count": n}
    # the steps with a throw, phase by phase (a phase a step did not have counts 0 s for it)
    thrown = [k for k, r in enumerate(records) if r.get("throw") is not None]
    throw_steps = None
    if thrown:
        throw_steps = {"count": len(thrown), "cycle_mean_s": float(cycle[thrown].mean()),
                       "cycle_median_s": float(np.median(cycle[thrown])),
                       "robot_mean_s": float(robot[thrown].mean()),
                       "robot_median_s": float(np.median(robot[thrown])),
                       # where the arm went on to the next grasp from (--decide direct): home, the throw's end, or
                       # turning on its way home
                       "next_grasp_from": {w: sum((records[k]["throw"].get("next_grasp_from") or "home") == w
                                                  for k in thrown) for w in ("home", "throw", "return")},
                       "perception_and_inference_wall_mean_s": float(perception[thrown].mean()),
                       "phases_mean_s": {key: float(np.mean([records[k]["robot_time"].get(key, 0.0) for k in thrown]))
                                         for key in ("grasp", "throw", "return", "landing_wait")}}
    return {
        "steps": n,
        "picks": int(picks),
        "mpph": picks / hours,
        "grasps_per_hour": grasps / hours,
        "grasp_success": grasps / n,
        "throw_accuracy": picks / grasps if grasps else None,
        "cycle_time_s": {"mean": float(cycle.mean()), "median": float(np.median(cycle))},
        "phases": phases,
        "throw_steps": throw_steps,
        "wall_steps_per_hour": 3600.0 * n / sum(r["wall_time"] for r in records),
    }


def print_report(rep: dict) -> None:
    print(f"bench mpph: {rep['steps']} test steps, {rep['picks']} picks")
    print(f"  MPPH {rep['mpph']:.0f} (robot time; grasp success {rep['grasp_success']:.0%}, throw accuracy "
          f"{(rep['throw_accuracy'] or 0):.0%}), grasps per hour {rep['grasps_per_hour']:.0f}")
    print(f"  cycle time mean {rep['cycle_time_s']['mean']:.2f} s: " + ", ".join(
        f"{k} {v['mean_s']:.2f} s (x{v['count']})" for k, v in rep["phases"].items()))
    t = rep.get("throw_steps")
    if t:
        print(f"  steps with a throw ({t['count']}): cycle mean {t['cycle_mean_s']:.2f} s, median "
              f"{t['cycle_median_s']:.2f} s (robot {t['robot_mean_s']:.2f} s + perception and inference "
              f"{t['perception_and_inference_wall_mean_s']:.2f} s): "
              + ", ".join(f"{k} {v:.2f} s" for k, v in t["phases_mean_s"].items())
              + f"; robot time median {t['robot_median_s']:.2f} s; the next grasp from "
              + ", ".join(f"{k} {v}" for k, v in t["next_grasp_from"].items()))
    print(f"  wall clock on this machine: {rep['wall_steps_per_hour']:.0f} steps per hour")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from tossingbot.cli.run_commands import add_eval_options

    add_eval_options(p, steps=100)


def run_from_args(args: argparse.Namespace) -> dict:
    """The test-mode run of ``tossingbot eval`` (its options), measured."""
    from tossingbot.cli.run_commands import eval_records, eval_rules

    records, _, settings, weights = eval_records(args)
    rep = mpph_from_records(records)
    # the weights that ran (the shipped file when --checkpoint is not given) and the test's rules, as eval records them
    rep.update({"bench": "mpph", "method": settings.method, "objects": settings.objects,
                "checkpoint": None if weights is None else str(weights),
                "rules": eval_rules(settings)})
    return rep
