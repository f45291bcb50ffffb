"""``tossingbot bench planners``: the Ruckig and TOPP-RA throw backends side by side, in one process.

Over N random targets in the landing zone (the annulus sector the cell's boxes span, at box-top
height) and N random post-grasp states (top-down grasps over the workspace, lifted), each backend
plans the same throws. Reported per backend: planning time (median, p99; wall clock of the whole
``plan_throw`` call: ballistics, release state, trajectory generation, sampling, validation), failure
rate by reason, release position and velocity error from FK / J qd on the sampled trajectory,
peak fraction of each limit, time to release, total duration and the lowest TCP point.
"""

from __future__ import annotations

import argparse
import platform
import time
from collections import Counter

import numpy as np

from planning.errors import PlanningError, Unreachable
from planning.grasp import top_down_orientation
from planning.kinematics import fk, ik, jacobian
from planning.release import optimal_release
from planning.throw import BACKENDS, plan_throw
from tossingbot.bench import check_count
from tossingbot.cell.arm import cell_arm, throw_input
from tossingbot.cell.config import Cell, load_cell


def landing_zone_targets(cell: Cell, n: int, rng: np.random.Generator) -> np.ndarray:
    """n random points (m) in the annulus sector spanned by the cell's box openings, at their height."""
    t = cell.boxes.targets
    rho, az = np.hypot(t[:, 0], t[:, 1]), np.arctan2(t[:, 1], t[:, 0])
    half = 0.5 * cell.boxes.size[0]
    r = rng.uniform(rho.min() - half, rho.max() + half, n)
    a = rng.uniform(az.min(), az.max(), n)
    return np.column_stack([r * np.cos(a), r * np.sin(a), rng.choice(t[:, 2], n)])


def random_post_grasp_states(cell: Cell, n: int, rng: np.random.Generator) -> np.ndarray:
    """n reachable post-grasp joint states (rad): top-down over the workspace, lifted 10-25 cm."""
    arm = cell_arm(cell)
    ws = cell.workspace
    out = []
    while len(out) < n:
        T = np.eye(4)
        T[:3, :3] = top_down_orientation(rng.uniform(-np.pi, np.pi))
        T[:3, 3] = [rng.uniform(*ws.x), rng.uniform(*ws.y), ws.z_bottom + rng.uniform(0.10, 0.25)]
        try:
            out.append(ik(arm, T, seed=cell.grasp_seed))
        except Unreachable:
            continue
    return np.array(out)


def _stats(x: list[float]) -> dict:
    if not x:
        return {"median": None, "p99": None, "max": None}
    a = np.asarray(x)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(np.max(a))}


def bench_planners(cell: Cell, n: int = 200, seed: int = 0) -> dict:
    check_count("--n", n)
    rng = np.random.default_rng(seed)
    arm = cell_arm(cell)
    t0 = time.perf_counter()
    cfg = optimal_release(arm, cell.release.c_d, cell.release.c_h, cell.limits, cell.release.velocity_margin)
    setup_s = time.perf_counter() - t0
    targets = landing_zone_targets(cell, n, rng)
    starts = random_post_grasp_states(cell, n, rng)
    throw_inputs = {b: throw_input(cell, backend=b, release_cfg=cfg) for b in BACKENDS}
    results = {}
    for backend in BACKENDS:  # warm-up: imports, first-call allocations
        plan_throw(arm, throw_inputs[backend], targets[0], starts[0])
    per = {b: {"time": [], "fail": Counter(), "pos_err": [], "vel_err": [], "peak": {}, "t_release": [],
               "duration": [], "min_tcp_z": []} for b in BACKENDS}
    for backend in BACKENDS:  # one pass per backend over the same inputs, in the same process
        for i in range(n):
            r = per[backend]
            t0 = time.perf_counter()
            try:
                plan = plan_throw(arm, throw_inputs[backend], targets[i], starts[i])
            except PlanningError as e:
                r["time"].append(time.perf_counter() - t0)
                r["fail"][type(e).__name__] += 1
                continue
            r["time"].append(time.perf_counter() - t0)
            tr = plan.trajectory
            k = tr.events["release"]
            p = fk(arm, tr.q[k])[:3, 3]
            v = jacobian(arm, tr.q[k])[:3] @ tr.qd[k]
            r["pos_err"].append(float(np.linalg.norm(p - plan.release.position)))
            r["vel_err"].append(float(np.linalg.norm(v - plan.release.velocity) / plan.release.speed))
            for key, val in tr.peak_fraction(cell.limits).items():
                r["peak"].setdefault(key, []).append(val)
            r["t_release"].append(k * tr.dt)
            r["duration"].append(tr.duration)
            r["min_tcp_z"].append(float(min(fk(arm, q)[2, 3] for q in tr.q[::5])))
    for backend, r in per.items():
        nfail = sum(r["fail"].values())
        results[backend] = {
            "planning_time_s": _stats(r["time"]),
            "failure_rate": nfail / n,
            "failures_by_reason": dict(r["fail"]),
            "release_position_error_m": _stats(r["pos_err"]),
            "release_velocity_error_rel": _stats(r["vel_err"]),
            "peak_limit_fraction": {k: float(np.max(v)) for k, v in r["peak"].items()},
            "time_to_release_s": _stats(r["t_release"]),
            "duration_s": _stats(r["duration"]),
            "min_tcp_height_m": float(np.min(r["min_tcp_z"])) if r["min_tcp_z"] else None,
        }
    tr_med = {b: results[b]["planning_time_s"]["median"] for b in BACKENDS}
    return {
        "bench": "planners",
        "n": n,
        "seed": seed,
        "cell": str(cell.path),
        "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                    "python": platform.python_version()},
        "release_configuration": {"max_speed_m_s": cfg.max_speed, "pitch_rad": cfg.pitch, "q": cfg.q.tolist(),
                                  "setup_time_s": setup_s},
        "table_height_m": cell.table_height,
        "backends": results,
        "toppra_over_ruckig_median_time": (tr_med["toppra"] / tr_med["ruckig"]
                                           if tr_med["ruckig"] and tr_med["toppra"] else None),
    }


def print_report(rep: dict) -> None:
    rc = rep["release_configuration"]
    print(f"bench planners: n = {rep['n']} random throws (seed {rep['seed']}), cell {rep['cell']}")
    print(f"  release configuration: max speed {rc['max_speed_m_s']:.3f} m/s, found once in {rc['setup_time_s']:.2f} s")
    rows = [
        ("planning time median (ms)", lambda b: b["planning_time_s"]["median"] * 1e3, "{:.3f}"),
        ("planning time p99 (ms)", lambda b: b["planning_time_s"]["p99"] * 1e3, "{:.3f}"),
        ("failure rate", lambda b: b["failure_rate"], "{:.1%}"),
        ("release position error max (m)", lambda b: b["release_position_error_m"]["max"], "{:.2e}"),
        ("release velocity error max (rel)", lambda b: b["release_velocity_error_rel"]["max"], "{:.2e}"),
        ("peak velocity / limit", lambda b: b["peak_limit_fraction"].get("velocity"), "{:.3f}"),
        ("peak acceleration / limit", lambda b: b["peak_limit_fraction"].get("acceleration"), "{:.3f}"),
        ("peak jerk / limit", lambda b: b["peak_limit_fraction"].get("jerk"), "{:.2f}"),
        ("time to release median (s)", lambda b: b["time_to_release_s"]["median"], "{:.3f}"),
        ("throw duration median (s)", lambda b: b["duration_s"]["median"], "{:.3f}"),
        ("lowest TCP point (m, base z)", lambda b: b["min_tcp_height_m"], "{:.3f}"),
    ]
    names = list(rep["backends"])
    print(f"  {'':34s}" + "".join(f"{n:>12s}" for n in names))
    for label, fn, fmt in rows:
        cells = []
        for n in names:
            try:
                v = fn(rep["backends"][n])
                cells.append(fmt.format(v) if v is not None else "-")
            except (TypeError, KeyError):
                cells.append("-")
        print(f"  {label:34s}" + "".join(f"{c:>12s}" for c in cells))
    for n in names:
        if rep["backends"][n]["failures_by_reason"]:
            print(f"  {n} failures: {rep['backends'][n]['failures_by_reason']}")
    if rep["toppra_over_ruckig_median_time"]:
        print(f"  TOPP-RA / Ruckig median planning time: {rep['toppra_over_ruckig_median_time']:.1f}x")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n", type=int, default=200, help="number of random throws (default 200)")


def run_from_args(args: argparse.Namespace) -> dict:
    return bench_planners(load_cell(args.cell), n=args.n, seed=args.seed)
