"""Where a run's greedy grasps failed, from its log and cell: what they went for, how near a bin wall, how sure the
network was, and how many came straight after a failure at the same spot.

A simulated step's grasp names the object it went for (``grasp.object``, logged since 2026-12-22: the one in the
fingers, else the nearest within ``drivers.pybullet.bin.AIM_RADIUS``; None for none near). The grasp point's
distance from the bin's walls is measured in x-y from the workspace's bounds (the walls' inner faces,
``[workspace] x, y`` of the cell file). Against a wall the open fingers fit only near the object's own direction
(``tossingbot.loop.grasp_space``), so leftovers lying along a wall are a failure of the cell's geometry more than of
the network, and the network's own probability says whether it knew.

Since 2026-12-24 a simulated grasp also says where it went on that object, as the object lay just before the
grasp (``grasp.aim``: the point in the object's frame and the closing direction against its long axis,
``tossingbot.cell.io.GraspAim``); the report then splits each object's grasps by the offset along the long axis
from the centre of mass and by the closing angle (``by_aim``), which tells a primitive that cannot hold a part of an
object from a network that aims badly.

Greedy grasps only (exploration left out; in test mode every grasp is greedy), held or not as the step's
``grasp_success`` says, as in ``tossingbot eval``: a grasp stopped by a protective stop or not planned is a failed
one, a grasp that held before a stop during the throw is not.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from tossingbot.analysis.summary import standard_error

#: the network's predicted success: below the first edge it "knew" the grasp was poor
PROBABILITY_EDGES = (0.1, 0.3, 0.5, 0.7, 0.9)
#: m: edges of the grasp point's signed offset along the object's long (x) axis from its centre of mass (``by_aim``)
AIM_OFFSET_EDGES = (-0.06, -0.03, 0.03, 0.06)
#: rad: the closing direction against the long axis: "along" below the first edge, "across" above the second
AIM_ANGLE_EDGES = (math.radians(30), math.radians(60))
#: an object whose long axis rises more than this (|x_axis_z|) stands or leans: its grasps are counted apart
STANDING_Z = 0.5
#: m: a failed grasp this near the previous step's failed grasp (x-y) is a repeat at the same spot
REPEAT_RADIUS = 0.06
LOW_PROBABILITY = 0.3


def across_wall_clearance(cell) -> float:
    """m: how far from a wall a grasp point must lie for a grasp whose fingers close across the wall's direction
    to be executable in ``cell`` (a ``Cell``): the open fingers' half-extent along the closing axis plus the loop's
    wall margin (``LoopConfig.wall_margin``; ``planning.grasp.fingers_inside_walls``). Nearer, only grasps close
    to the wall's own direction fit: the default of "at a wall" here (8.3 cm for the RG2 of configs/sim.toml)."""
    from planning.tool import gripper_geometry
    from tossingbot.loop.config import LoopConfig

    g = gripper_geometry(cell.gripper)
    return g.max_opening / 2 + g.finger_thickness + LoopConfig().wall_margin


def wall_distance(xy, x_bounds, y_bounds) -> float:
    """The x-y distance (m) of the point ``xy`` (base frame) from the nearest of the bin's four walls, whose inner
    faces are at ``x_bounds`` and ``y_bounds`` (m); negative outside the bin."""
    x, y = float(xy[0]), float(xy[1])
    return min(x - x_bounds[0], x_bounds[1] - x, y - y_bounds[0], y_bounds[1] - y)


def aim_class(aim: dict, centre_of_mass_x: float) -> tuple[str, str]:
    """(offset bin, angle class) of a grasp's ``aim`` (``tossingbot.cell.io.GraspAim`` as logged): where along the
    object's long axis from its centre of mass (x in the object's frame, ``centre_of_mass_x`` m; bins of
    ``AIM_OFFSET_EDGES``, e.g. "+3..+6 cm"), and how the fingers closed against that axis ("along", "diagonal",
    "across"; "standing" for an object standing or leaning, whose long axis is not along the floor)."""
    if abs(aim["x_axis_z"]) > STANDING_Z:
        return "any", "standing"
    d = float(aim["in_object"][0]) - centre_of_mass_x
    cm = [round(100 * e) for e in AIM_OFFSET_EDGES]
    k = int(np.searchsorted(AIM_OFFSET_EDGES, d, side="right"))
    names = [f"< {cm[0]:+d} cm", *(f"{a:+d}..{b:+d} cm" for a, b in itertools.pairwise(cm)), f"> {cm[-1]:+d} cm"]
    a = min(aim["angle"], math.pi - aim["angle"])  # the two fingers are alike: 0..pi/2 from the axis
    angle = "along" if a < AIM_ANGLE_EDGES[0] else "diagonal" if a < AIM_ANGLE_EDGES[1] else "across"
    return names[k], angle


def _check_positive(value: float, name: str) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite distance > 0 m, got {value!r}")


def _rate(pair: list[int]) -> dict:
    n, held = pair
    p = held / n if n else None
    return {"grasps": n, "held": held, "success": p, "success_se": standard_error(p, n)}


def grasp_failure_report(records: list[dict], x_bounds, y_bounds, wall_near: float,
                         repeat_radius: float = REPEAT_RADIUS, since: int | None = None,
                         until: int | None = None) -> dict:
    """The greedy grasps of ``records`` (a run's steps, in order) from step ``since`` on and before ``until``:

    ``by_object``: {object ("none": no object near): {"at_wall" / "away": {grasps, held, success, success_se}}}
    (at a wall: the grasp point within ``wall_near`` m of one); ``failures``: {object: {"at_wall", "away",
    "low_probability" (the network gave it less than ``LOW_PROBABILITY``), "total"}}; ``by_probability``: the
    success per bin of the network's predicted probability (``PROBABILITY_EDGES``; is it calibrated?);
    ``by_aim``: {object: {offset bin: {angle class: {grasps, held, ...}}}} (``aim_class``) for grasps whose log
    says where on the object they went (``grasp.aim``, simulated runs since 2026-12-24); ``repeats``: failures
    within ``repeat_radius`` m of the previous step's failed grasp; ``longest_failure_run`` and
    ``failure_runs_of_10``: consecutive failed greedy grasps (of one cell: a ``run --actors N`` log's records are
    followed per ``actor``). JSON-ready. Raises ValueError for a log whose grasps do not name their object (real
    cells, or simulated logs before 2026-12-22) or with no greedy
    grasp in the steps asked for."""
    _check_positive(wall_near, "wall_near")
    _check_positive(repeat_radius, "repeat_radius")
    chosen = [r for r in records if (since is None or r["step"] >= since) and (until is None or r["step"] < until)]
    greedy = [r for r in chosen if not (r.get("grasp") or {}).get("explored", False)]
    if not greedy:
        raise ValueError("no greedy grasp in the steps asked for" + ("" if since is None and until is None else
                         f" (from {since}, before {until})"))
    if not all("object" in (r.get("grasp") or {}) for r in greedy):
        raise ValueError("the log's grasps do not name the object they went for (grasp.object: simulated runs "
                         "logged since 2026-12-22)")
    edges = (0.0, *PROBABILITY_EDGES, 1.0 + 1e-9)
    by_object: dict[str, dict[str, list[int]]] = {}
    failures: dict[str, dict[str, int]] = {}
    by_p = [[0, 0] for _ in range(len(edges) - 1)]
    by_aim: dict[str, dict[str, dict[str, list[int]]]] = {}
    repeats, longest, runs_of_10 = 0, 0, 0
    run: dict = {}  # per cell (``actor`` of a ``run --actors N`` log, else one): failures in a row so far
    prev_fail_xy: dict = {}  # per cell: its last failed grasp's point, while its failures run on
    for r in greedy:
        a = r.get("actor")
        g = r["grasp"]
        name = g["object"] or "none"
        held = bool(r.get("grasp_success"))
        xy = np.asarray(g["position"][:2], dtype=float)
        near = wall_distance(xy, x_bounds, y_bounds) < wall_near
        cell = by_object.setdefault(name, {"at_wall": [0, 0], "away": [0, 0]})["at_wall" if near else "away"]
        cell[0] += 1
        cell[1] += held
        if g.get("aim") is not None:
            offset, angle = aim_class(g["aim"], centre_of_mass_x(name))
            pair = by_aim.setdefault(name, {}).setdefault(offset, {}).setdefault(angle, [0, 0])
            pair[0] += 1
            pair[1] += held
        p = g.get("probability")
        if p is not None and math.isfinite(p):
            k = min(int(np.searchsorted(edges, p, side="right")) - 1, len(by_p) - 1)
            by_p[max(k, 0)][0] += 1
            by_p[max(k, 0)][1] += held
        if held:
            longest, run[a], prev_fail_xy[a] = max(longest, run.get(a, 0)), 0, None
            continue
        f = failures.setdefault(name, {"total": 0, "at_wall": 0, "away": 0, "low_probability": 0})
        f["total"] += 1
        f["at_wall" if near else "away"] += 1
        f["low_probability"] += p is not None and p < LOW_PROBABILITY
        if prev_fail_xy.get(a) is not None and np.linalg.norm(xy - prev_fail_xy[a]) <= repeat_radius:
            repeats += 1
        prev_fail_xy[a] = xy
        run[a] = run.get(a, 0) + 1
        if run[a] == 10:
            runs_of_10 += 1
    longest = max([longest, *run.values()])
    n_fail = sum(f["total"] for f in failures.values())
    return {"steps": len(chosen), "greedy_grasps": len(greedy), "failed": n_fail,
            "from": since, "until": until, "wall_near": wall_near, "repeat_radius": repeat_radius,
            "low_probability": LOW_PROBABILITY,
            "by_object": {k: {w: _rate(v) for w, v in sides.items()} for k, sides in sorted(by_object.items())},
            "failures": dict(sorted(failures.items(), key=lambda kv: -kv[1]["total"])),
            "by_probability": [{"from": edges[i], "to": min(edges[i + 1], 1.0), **_rate(v)}
                               for i, v in enumerate(by_p)],
            "by_aim": {k: {o: {a: _rate(v) for a, v in sorted(angles.items())} for o, angles in sorted(offs.items())}
                       for k, offs in sorted(by_aim.items())},
            "repeats": repeats, "longest_failure_run": longest, "failure_runs_of_10": runs_of_10}


def centre_of_mass_x(name: str) -> float:
    """x (m) of the object's centre of mass in its own frame (``drivers.pybullet.objects.SHAPES``; 0 for a URDF
    object, whose frame sits at its centre of mass)."""
    from tossingbot.analysis.throw_labels import object_centre_of_mass

    com = object_centre_of_mass(name)
    return 0.0 if com is None else float(com[0])


def format_grasp_failures(name: str, rep: dict) -> str:
    """A plain-text account of ``grasp_failure_report``'s result."""
    def pct(d: dict) -> str:
        if not d["grasps"]:
            return "      -        "
        return f"{100 * d['success']:5.1f} +-{100 * d['success_se']:4.1f} ({d['grasps']:3d})"

    cm = 100 * rep["wall_near"]
    lines = [f"{name}: {rep['greedy_grasps']} greedy grasps of {rep['steps']} steps, {rep['failed']} failed; "
             f"{rep['repeats']} failures within {100 * rep['repeat_radius']:.0f} cm of the step before's failure; "
             f"longest run of failures {rep['longest_failure_run']} ({rep['failure_runs_of_10']} runs of 10 or more)",
             f"  object      held % at a wall (< {cm:.1f} cm)   held % away from the walls"]
    for obj, sides in rep["by_object"].items():
        lines.append(f"  {obj:10s}  {pct(sides['at_wall'])}          {pct(sides['away'])}")
    lines.append(f"  failures: object, total, at a wall, away, given p < {rep['low_probability']}")
    for obj, f in rep["failures"].items():
        lines.append(f"  {obj:10s}  {f['total']:4d}  {f['at_wall']:4d}  {f['away']:4d}  {f['low_probability']:4d}")
    if rep.get("by_aim"):
        lines.append("  where on the object (along its long axis from the centre of mass) and how the fingers closed")
        for obj, offs in rep["by_aim"].items():
            for off, angles in offs.items():
                cells = "  ".join(f"{a} {pct(d)}" for a, d in angles.items())
                lines.append(f"  {obj:10s}  {off:12s}  {cells}")
    lines.append("  predicted p   held %")
    for b in rep["by_probability"]:
        lines.append(f"  {b['from']:.1f}-{b['to']:.1f}     {pct(b)}")
    return "\n".join(lines)
