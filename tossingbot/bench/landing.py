"""``tossingbot bench landing``: the overhead camera's landing tracking (``tossingbot.perception.landing``)
against the simulator's truth, over real scripted throws in the simulator (some aimed to miss), in the cell of
``--cell`` or, with ``--cells K``, in K generated cells (``tossingbot.cell.generate``), each scored on its own.
Every cell is checked (``tossingbot.cell.validation.check_cell``) before its simulator is built."""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from drivers.interface import DriverError
from planning.errors import PlanningError
from tossingbot.bench import check_count, check_length
from tossingbot.cell.config import load_cell
from tossingbot.perception.landing import LandingThresholds, LandingTracker, during_times, flight_time

REST_SPEED = 5e-3  # m/s: every object slower than this = at rest
REST_TIMEOUT = 4.0  # s of simulated time after the release to wait for rest


def _at_rest(sim) -> bool:
    return all(np.linalg.norm(sim.object_velocity(b)) < REST_SPEED for b in sim.objects)


def scripted_throw(sim, cell, arm, name: str, aim, rng, capture_during: bool = True) -> dict | None:
    """One scripted grasp-and-throw of a fresh ``name`` object at ``aim`` (m) in ``sim`` (a ``SimCell``),
    capturing the overhead frames for tracking (``tossingbot.bench.single_throw``'s steps, plus the cameras).

    Returns None if the grasp or the throw could not be executed (the cell is then unusable if the arm
    stopped), else a dict: ``body``, ``before``/``after`` frames, ``during`` frames, ``crossing`` (the true
    crossing of the aim height, or None), ``times`` (s after the release of the during frames), ``flight_time``
    (the planned flight's, s), ``aim``, ``rest`` (true rest position) and ``truth_box``.
    """
    from planning.grasp import plan_grasp
    from planning.throw import plan_throw
    from tossingbot.bench.single_throw import GRASP_REGION, execute, grasp_angle
    from tossingbot.cell.arm import throw_input

    cam = sim.cameras["overhead"]
    ws = cell.workspace
    centre = np.array([(ws.x[0] + ws.x[1]) / 2, (ws.y[0] + ws.y[1]) / 2])
    body = sim.place_object(name, centre + rng.uniform(-GRASP_REGION, GRASP_REGION, 2),
                            yaw=float(rng.uniform(-np.pi, np.pi)))
    com, _ = sim.object_pose(body)
    grasp = plan_grasp(arm, cell.limits, np.array(sim.robot.getActualQ()), com, grasp_angle(sim, body),
                       dt=cell.dt, close_time=arm.gripper.close_time, ik_seed=getattr(cell, "grasp_seed", None))
    execute(sim, cell, grasp.trajectory, {"gripper_close_command": lambda: sim.gripper.close(blocking=False)})
    sim.robot.wait(0.1)
    if not (sim.gripper.is_holding() and sim.in_contact_with_gripper(body)):
        sim.remove_object(body)
        sim.gripper.open()
        sim.robot.moveJ(cell.home)
        return None
    before = cam.read()
    plan = plan_throw(arm, throw_input(cell), aim, np.array(sim.robot.getActualQ()))
    k_rel = plan.trajectory.events["release"]
    times = during_times(plan.release.position, plan.release.velocity, float(aim[2]), cell.release.gravity)
    state = {"prev": sim.object_pose(body)[0], "cross": None, "t_rel": None, "next": 0}
    during = []

    def after_tick(k: int) -> None:
        pos = sim.object_pose(body)[0]
        if k >= k_rel:
            if state["t_rel"] is None:
                state["t_rel"] = sim.robot.time
            prev = state["prev"]
            if state["cross"] is None and prev[2] > aim[2] >= pos[2]:
                a = (prev[2] - aim[2]) / (prev[2] - pos[2])
                state["cross"] = prev + a * (pos - prev)
            if capture_during and state["next"] < len(times) \
                    and sim.robot.time - state["t_rel"] >= times[state["next"]] - 1e-9:
                during.append(cam.snapshot())  # rendered only if the tracker looks at it (the same image)
                state["next"] += 1
        state["prev"] = pos

    execute(sim, cell, plan.trajectory, {"gripper_open_command": lambda: sim.gripper.open(blocking=False)},
            after_tick=after_tick)
    t_end = sim.robot.time + REST_TIMEOUT
    while sim.robot.time < t_end:
        sim.robot.step_period()
        after_tick(k_rel)
        done_capturing = not capture_during or state["next"] >= len(times)
        if done_capturing and state["cross"] is not None and round(sim.robot.time / cell.dt) % 25 == 0 \
                and _at_rest(sim):
            break
    sim.robot.moveJ(cell.home, speed=3.0, acceleration=6.0)  # the arm out of the overhead camera's view
    t_end = sim.robot.time + 1.0
    while sim.robot.time < t_end and not _at_rest(sim):
        sim.robot.wait(0.05)
    after = cam.read()
    rest = sim.object_pose(body)[0]
    inside = sim.box_of(rest)
    truth = inside if (inside is not None and rest[2] < cell.boxes.targets[inside, 2]) else None
    return {"body": body, "before": before, "after": after, "during": during, "crossing": state["cross"],
            "times": times[:len(during)], "aim": np.asarray(aim, dtype=float),
            "flight_time": flight_time(plan.release.position, plan.release.velocity, float(aim[2]),
                                       cell.release.gravity),
            "rest": rest, "truth_box": truth}


def _during_hits(tracker: LandingTracker, shot: dict) -> list[int]:
    """Indices of the during frames in which the object is seen inside a box (a diagnostic of the frame rate)."""
    hits = []
    for i, frame in enumerate(shot["during"]):
        d = tracker._detect(shot["before"], frame, in_box_only=True)
        if d.new and tracker._landing(d.new[0], 0, 0, "during").box is not None:
            hits.append(i)
    return hits


def landing_accuracy(cell, n_throws: int, seed: int = 0, noise: bool = False, objects=("seen",),
                     aim_spread: float = 0.10, throws_per_cell: int = 12, thresholds: LandingThresholds | None = None,
                     capture_during: bool = True, first_cell: int = 0, progress=None, inspect=None) -> dict:
    """Real scripted throws in the simulator, tracked from the overhead camera, scored against the truth.

    Each throw (``scripted_throw``): one object drawn from ``objects`` is placed in the bin, grasped top-down
    at its centre of mass and thrown physics-only at a random box's target moved by a uniform offset of up to
    ``aim_spread`` m in x and y (so that some throws miss: rims, the table, other boxes). The overhead frame
    "before" is read after the grasp (the arm over the bin); "during" frames every ``DURING_PERIOD`` s for
    ``DURING_WINDOW`` s from ``DURING_LEAD`` x the flight time after the release; "after" once the objects are
    at rest and the arm is back home. Thrown objects stay where they land, so later throws land among earlier
    ones; every ``throws_per_cell`` throws a fresh cell starts. Truth: the simulator's box of the object's rest
    position (below the box top), as ``single_throw`` scores a throw. Cell c (0, 1, ...) draws from its own
    generator (seed, c), so ``first_cell`` replays the tail of a longer run. ``progress(k, n, row)`` and
    ``inspect(row, shot)`` (the frames; see ``scripted_throw``) are called after every throw.

    Returns a dict: ``box_accuracy`` (fraction of throws whose tracked box == truth; with the during frames),
    ``box_accuracy_after_only`` (the final image only), counts, the errors of p_hat against the true rest point
    and against the true crossing of the target height, and every throw.
    """
    from drivers.pybullet.cell import SimCell
    from drivers.pybullet.objects import resolve_objects
    from tossingbot.cell.arm import cell_arm
    from tossingbot.cell.sim_spec import sim_spec

    if n_throws < 1:
        raise ValueError(f"n_throws must be >= 1, got {n_throws}")
    arm = cell_arm(cell)
    pool = resolve_objects(list(objects))
    rows: list[dict] = []
    sim, tracker, rng, n_cells, in_cell, skipped = None, None, None, first_cell, 0, 0
    t0 = time.perf_counter()
    try:
        while len(rows) < n_throws:
            if sim is None or in_cell >= throws_per_cell:
                if sim is not None:
                    sim.close()
                sim = SimCell(sim_spec(cell, seed * 1000 + n_cells), noise=noise)
                rng = np.random.default_rng([seed, n_cells])
                tracker = LandingTracker.from_cell(cell, sim.cameras["overhead"], thresholds)
                n_cells, in_cell = n_cells + 1, 0
            name = pool[int(rng.integers(len(pool)))]
            box = int(rng.integers(len(cell.boxes.targets)))
            aim = cell.boxes.targets[box] + np.array([*rng.uniform(-aim_spread, aim_spread, 2), 0.0])
            try:
                shot = scripted_throw(sim, cell, arm, name, aim, rng, capture_during)
            except (PlanningError, DriverError):  # a protective stop or an unplannable aim: not a landing to score
                shot = None
                sim.close()
                sim = None
            if shot is None:
                skipped += 1
                continue
            in_cell += 1
            t1 = time.perf_counter()
            land = tracker.observe(shot["before"], shot["after"], shot["during"])
            dt_obs = time.perf_counter() - t1
            land_after = tracker.observe(shot["before"], shot["after"]) if land.source == "during" else land
            rest, crossing, truth = shot["rest"], shot["crossing"], shot["truth_box"]
            row = {"cell": n_cells - 1, "object": name, "aimed_box": box, "truth_box": truth,
                   "tracked_box": land.box, "correct": land.box == truth,
                   "tracked_box_after_only": land_after.box, "correct_after_only": land_after.box == truth,
                   "rest_point": rest.tolist(), "crossing_point": None if crossing is None else crossing.tolist(),
                   "n_during": len(shot["during"]), "observe_s": dt_obs,
                   "during_hits": _during_hits(tracker, shot) if land.source == "during" else None,
                   **{("tracked_" + k if k == "rest_point" else k): v for k, v in land.to_dict().items() if k != "box"}}
            if land.p_hat is not None:
                row["p_hat_rest_error"] = float(np.linalg.norm(land.p_hat[:2] - rest[:2]))
                if crossing is not None:
                    row["p_hat_crossing_error"] = float(np.linalg.norm(land.p_hat[:2] - crossing[:2]))
                    if land.box is not None:
                        row["target_crossing_error"] = float(np.linalg.norm(cell.boxes.targets[land.box, :2]
                                                                            - crossing[:2]))
            if crossing is not None and shot["during"]:  # the fall frames' crossing estimate (any landing)
                t2 = time.perf_counter()
                est = tracker.crossing(shot["before"], shot["during"], shot["times"], float(shot["aim"][2]),
                                       shot["flight_time"])
                row["crossing_s"] = time.perf_counter() - t2
                row["crossing_estimate"] = None if est is None else est.tolist()
                if est is not None:
                    row["crossing_estimate_error"] = float(np.linalg.norm(est[:2] - crossing[:2]))
            rows.append(row)
            if progress is not None:
                progress(len(rows), n_throws, row)
            if inspect is not None:
                inspect(row, shot)
    finally:
        if sim is not None:
            sim.close()

    def stats(key: str, where) -> dict | None:
        v = np.array([r[key] for r in rows if key in r and where(r)])
        if len(v) == 0:
            return None
        return {"n": len(v), "median_m": float(np.median(v)), "p90_m": float(np.percentile(v, 90)),
                "max_m": float(v.max())}

    def in_box(r) -> bool:
        return r["correct"] and r["truth_box"] is not None

    def elsewhere(r) -> bool:
        return r["correct"] and r["truth_box"] is None and r["p_hat"] is not None

    boxed = [r for r in rows if r["truth_box"] is not None]
    return {
        "bench": "landing", "n_throws": len(rows), "skipped": skipped, "seed": seed, "noise": noise,
        "objects": list(objects), "aim_spread_m": aim_spread, "throws_per_cell": throws_per_cell,
        "capture_during": capture_during,
        "box_accuracy": float(np.mean([r["correct"] for r in rows])),
        "box_accuracy_after_only": float(np.mean([r["correct_after_only"] for r in rows])),
        "correct": int(sum(r["correct"] for r in rows)),
        "truth_in_a_box": len(boxed), "truth_in_a_box_correct": int(sum(r["correct"] for r in boxed)),
        "truth_elsewhere": len(rows) - len(boxed),
        "from_during_frames": int(sum(r["source"] == "during" for r in rows)),
        "not_seen": int(sum(r["p_hat"] is None for r in rows)),
        "p_hat_vs_rest_in_box": stats("p_hat_rest_error", in_box),
        "p_hat_vs_rest_elsewhere": stats("p_hat_rest_error", elsewhere),
        "p_hat_vs_crossing_in_box": stats("p_hat_crossing_error", in_box),
        "box_target_vs_crossing": stats("target_crossing_error", in_box),
        "p_hat_vs_crossing_elsewhere": stats("p_hat_crossing_error", elsewhere),
        "crossing_estimate_vs_crossing_elsewhere": stats("crossing_estimate_error", elsewhere),
        "crossing_estimate_vs_crossing_in_box": stats("crossing_estimate_error", in_box),
        "crossing_estimate_vs_crossing_not_seen": stats("crossing_estimate_error",
                                                        lambda r: r["truth_box"] is None and r["p_hat"] is None),
        "crossing_estimate_missing_elsewhere": int(sum(1 for r in rows if elsewhere(r)
                                                       and r.get("crossing_estimate", 0) is None)),
        "observe_s_median": float(np.median([r["observe_s"] for r in rows])),
        "wall_s": time.perf_counter() - t0,
        "throws": rows,
    }


def print_cell_report(rep: dict) -> None:
    """Human-readable summary of a ``landing_accuracy`` report."""
    def cm(s: dict | None) -> str:
        return "-" if s is None else f"median {s['median_m'] * 100:.1f} cm, p90 {s['p90_m'] * 100:.1f} cm (n {s['n']})"

    print(f"landing tracking vs simulator truth: {rep['n_throws']} scripted throws of {rep['objects']} (seed "
          f"{rep['seed']}, camera noise {'on' if rep['noise'] else 'off'}, aim spread {rep['aim_spread_m']} m)")
    print(f"  box == truth: {rep['correct']}/{rep['n_throws']} = {rep['box_accuracy']:.1%} "
          f"(final image only: {rep['box_accuracy_after_only']:.1%}); truth in a box {rep['truth_in_a_box']} "
          f"({rep['truth_in_a_box_correct']} right), elsewhere {rep['truth_elsewhere']}; "
          f"found in the during frames {rep['from_during_frames']}, not seen {rep['not_seen']}")
    print(f"  p_hat vs true rest point: in a box {cm(rep['p_hat_vs_rest_in_box'])}; "
          f"elsewhere {cm(rep['p_hat_vs_rest_elsewhere'])}")
    print(f"  vs the true crossing of the target height (in a box): p_hat {cm(rep['p_hat_vs_crossing_in_box'])}; "
          f"box target {cm(rep['box_target_vs_crossing'])}")
    print(f"  vs the true crossing (landed elsewhere): rest point {cm(rep['p_hat_vs_crossing_elsewhere'])}; "
          f"the fall frames' crossing estimate {cm(rep['crossing_estimate_vs_crossing_elsewhere'])} "
          f"(none found: {rep['crossing_estimate_missing_elsewhere']}); in a box, the crossing estimate "
          f"{cm(rep['crossing_estimate_vs_crossing_in_box'])}; not seen at rest (e.g. off the table) "
          f"{cm(rep['crossing_estimate_vs_crossing_not_seen'])}")
    print(f"  observe() median {rep['observe_s_median'] * 1e3:.0f} ms; wall {rep['wall_s']:.0f} s")
    for r in rep["throws"]:
        if not r["correct"]:
            print(f"    wrong: {r['object']} aimed at box {r['aimed_box']}: truth {r['truth_box']}, tracked "
                  f"{r['tracked_box']} ({r['source']}), rest {np.round(r['rest_point'], 3).tolist()}")


def cells_accuracy(n_cells: int, n_throws: int, seed: int = 0, n_boxes: int | None = None, cell_dir=None,
                   progress=None, **options) -> dict:
    """``landing_accuracy`` in ``n_cells`` generated cells: cell i is ``make_cell(seed + i, n_boxes)`` (written to
    ``cell_dir``, default a temporary directory) and gets ``n_throws`` throws drawn from seed ``seed + i``.
    ``options`` go to ``landing_accuracy``. Returns ``cells`` (each cell's report, with its ``cell_seed``,
    ``cell_file``, ``n_boxes`` and ``camera``), the pooled counts and the worst cell's accuracy."""
    import tempfile
    from pathlib import Path

    from tossingbot.cell.generate import make_cell

    if n_cells < 1:
        raise ValueError(f"--cells must be >= 1, got {n_cells}")
    cell_dir = Path(cell_dir) if cell_dir else Path(tempfile.mkdtemp(prefix="tossingbot-cells-"))
    reports = []
    for i in range(n_cells):
        cell_seed = seed + i
        path = cell_dir / f"cell-s{cell_seed}.toml"
        cell, _, _ = make_cell(cell_seed, n_boxes, path)
        cam = cell.cameras["overhead"]

        def step(k: int, n: int, row: dict, i=i) -> None:
            if progress is not None:
                progress(i * n_throws + k, n_cells * n_throws, row)

        rep = landing_accuracy(cell, n_throws, seed=cell_seed, progress=step, **options)
        rep.update(cell_seed=cell_seed, cell_file=str(path), n_boxes=len(cell.boxes.targets),
                   camera={"position": cam.position.tolist(), "look_at": cam.look_at.tolist(), "up": cam.up.tolist()},
                   box_distances_m=np.hypot(cell.boxes.targets[:, 0], cell.boxes.targets[:, 1]).tolist())
        reports.append(rep)
    total = sum(r["n_throws"] for r in reports)
    correct = sum(r["correct"] for r in reports)
    return {"bench": "landing", "cells": reports, "n_cells": n_cells, "seed": seed, "n_boxes": n_boxes,
            "noise": options.get("noise", False), "n_throws": total, "correct": correct,
            "box_accuracy": correct / total, "min_cell_box_accuracy": min(r["box_accuracy"] for r in reports),
            "wall_s": sum(r["wall_s"] for r in reports)}


def print_report(rep: dict) -> None:
    """Human-readable summary of a ``landing_accuracy`` report, or of ``cells_accuracy``'s: one block per cell."""
    if "cells" not in rep:
        print_cell_report(rep)
        return
    print(f"landing tracking vs simulator truth in {rep['n_cells']} generated cells (seeds {rep['seed']}.."
          f"{rep['seed'] + rep['n_cells'] - 1}, camera noise {'on' if rep['noise'] else 'off'}): "
          f"{rep['correct']}/{rep['n_throws']} = {rep['box_accuracy']:.1%} box == truth; worst cell "
          f"{rep['min_cell_box_accuracy']:.1%}; wall {rep['wall_s']:.0f} s")
    for r in rep["cells"]:
        d = r["box_distances_m"]
        print(f"cell seed {r['cell_seed']} ({r['n_boxes']} boxes, {min(d):.2f}..{max(d):.2f} m; overhead camera at "
              f"{np.round(r['camera']['position'], 2).tolist()} m; {r['cell_file']}):")
        print_cell_report(r)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--throws", type=int, default=200, help="number of throws (default 200)")
    p.add_argument("--noise", action="store_true", help="camera noise model on")
    p.add_argument("--objects", nargs="+", default=["seen"], help="object names, sets or URDF paths")
    p.add_argument("--aim-spread", dest="aim_spread", type=float, default=0.10,
                   help="m, uniform aim offset in x and y so that some throws miss (default 0.10)")
    p.add_argument("--no-during", dest="no_during", action="store_true",
                   help="track from the final image only (no frames during the fall)")
    p.add_argument("--cells", type=int, default=None, metavar="K",
                   help="run in K generated cells (`make-cell --seed S+i`, i < K, S = --seed) instead of --cell, "
                        "--throws in each, and report each cell")
    p.add_argument("--boxes", type=int, default=None, metavar="N",
                   help="with --cells: N boxes per generated cell (default: drawn from 1..12 per seed)")
    p.add_argument("--cells-dir", dest="cells_dir", default=None, metavar="DIR",
                   help="with --cells: where to write the generated cell files (default: a temporary directory)")


def run_from_args(args: argparse.Namespace) -> dict:
    from tossingbot.cell.validation import check_cell

    def progress(k: int, n: int, row: dict) -> None:
        print(f"\r{k}/{n} throws", end="", file=sys.stderr, flush=True)

    check_count("--throws", args.throws)  # before a generated cell is written or a simulator built
    check_length("--aim-spread", args.aim_spread)
    options = {"noise": args.noise, "objects": tuple(args.objects), "aim_spread": args.aim_spread,
               "capture_during": not args.no_during}
    if args.cells is not None:
        report = cells_accuracy(args.cells, args.throws, args.seed, args.boxes, args.cells_dir, progress, **options)
    else:
        if args.boxes is not None or args.cells_dir is not None:
            raise ValueError("--boxes and --cells-dir go with --cells K (generated cells)")
        cell = load_cell(args.cell)
        check_cell(cell)  # before the simulator is built: CellError names the box or camera
        report = landing_accuracy(cell, args.throws, args.seed, progress=progress, **options)
    print(file=sys.stderr)
    return report
