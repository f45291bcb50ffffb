"""What a run's throwing head was taught: the residual labels of its throws, hits and misses apart.

A throw released from r at horizontal speed v that landed at p-hat has the residual label
delta_bar = v - v_hat(p-hat) (Sec. VI), where v_hat(p) is the 45-degree ballistic speed that lands at p
from r: the speed physics lacked on that throw. It is Residual-physics' label; for every method it says
how far from physics the world was on that throw. Split by hits and misses it shows what a throw loss on
every observed throw learns from: in the simulator most misses are objects that slipped or tumbled and
landed far short, so their labels are large and positive, and a head trained on all throws is pushed
faster on average, good grasps included (docs/RESULTS.md).

The release point is recomputed from the cell (``planning.ballistics.plan_release`` for the target box, the
point the throw plan uses), so old logs need no extra fields.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from drivers.pybullet.objects import SHAPES
from planning.ballistics import horizontal_speed_for_landing, plan_release, residual_label
from planning.errors import PlanningError


@dataclass(frozen=True)
class LabelWindow:
    """Steps ``first``..``last`` (inclusive) of one run; speeds in m/s.

    throws / hits: throws whose landing was observed (exploration included: these are the labels the
    replay holds), and those in the target box. label_hits_median, label_misses_median (and _mean):
    delta_bar of those throws. misses_short_median (m): how far short of the target the misses landed, in
    horizontal distance from the release point (negative: long). greedy_throws: observed throws after a
    greedy grasp at a greedy speed; greedy_offset_mean: the mean of v - v_hat(target) over them (what the
    method added to physics; 0 for Physics-only); greedy_landing_error_median: the median
    |v_hat(p-hat) - v_hat(target)| over them (the landing error, in the speed physics would need, at the point
    the label used: 0 for a hit labelled at its box's target). greedy_true_throws / greedy_true_landing_error_median:
    the same at the simulator's true crossing of the box tops (``truth.crossing_point``, logged since 2026-12-19),
    over the greedy throws that have one: the landing error a method's throws actually had. None where the count
    is 0.
    """

    first: int
    last: int
    throws: int
    hits: int
    label_hits_median: float | None
    label_hits_mean: float | None
    label_misses_median: float | None
    label_misses_mean: float | None
    misses_short_median: float | None
    greedy_throws: int
    greedy_offset_mean: float | None
    greedy_landing_error_median: float | None
    greedy_true_throws: int = 0
    greedy_true_landing_error_median: float | None = None


def _stat(f, x: list[float]) -> float | None:
    return float(f(x)) if x else None


def _observed(r: dict, targets: np.ndarray, release: dict, c_d: float, c_h: float, g: float):
    """(release plan, p-hat, delta_bar) of a logged step's observed throw, or None (no throw, landing not
    seen, or a landing no 45-degree flight reaches). ``release`` caches the plans per box."""
    t, landing = r.get("throw"), r.get("landing") or {}
    if not t or landing.get("p_hat") is None:
        return None
    # the point the run's label used (logged from 2026-12-13 on; older logs have the rest point p_hat only)
    rel = _release(r, targets, release, c_d, c_h, g)
    p_hat = np.asarray(landing.get("label_point") or landing["p_hat"], float)
    try:
        return rel, p_hat, residual_label(t["speed_xy"], rel.position, p_hat, g)
    except PlanningError:  # landed above the release's 45-degree line: no ballistic speed lands there
        return None


def _release(r: dict, targets: np.ndarray, release: dict, c_d: float, c_h: float, g: float):
    """The release plan of a logged step's target box (``release`` caches the plans per box)."""
    box = int(r["target_box"])
    if not 0 <= box < len(targets):
        raise ValueError(f"step {r['step']}: target_box {box} is not one of the cell's {len(targets)} boxes")
    if box not in release:
        release[box] = plan_release(targets[box], c_d, c_h, g)
    return release[box]


def _greedy(r: dict) -> bool:
    return not r["throw"].get("explored") and not (r.get("grasp") or {}).get("explored")


def _true_landing_error(r: dict, rel, g: float) -> float | None:
    """|v_hat(crossing) - v_hat(target)| (m/s) at the simulator's true crossing of the box tops, or None (not
    logged, or a crossing no 45-degree flight from ``rel`` reaches)."""
    crossing = (r.get("truth") or {}).get("crossing_point")
    if crossing is None:
        return None
    try:
        return abs(horizontal_speed_for_landing(rel.position, np.asarray(crossing, float), g) - rel.horizontal_speed)
    except PlanningError:
        return None


def throw_labels(records: list[dict], targets: np.ndarray, c_d: float, c_h: float, g: float,
                 window: int = 500) -> list[LabelWindow]:
    """Per window of ``window`` logged steps: the labels of the observed throws (see ``LabelWindow``).

    ``targets`` (N, 3): the boxes' target points in the base frame (m), indexed by a record's target_box;
    ``c_d``, ``c_h``: release circle radius and height (m); ``g``: gravity (m/s^2).
    """
    if window < 1:
        raise ValueError(f"window must be >= 1 step, got {window}")
    targets = np.asarray(targets, dtype=float)
    release = {}
    out = []
    for i in range(0, len(records), window):
        chunk = records[i:i + window]
        hit_l, miss_l, short, offsets, errors, true_errors = [], [], [], [], [], []
        for r in chunk:
            seen = _observed(r, targets, release, c_d, c_h, g)
            if seen is None:
                continue
            rel, p_hat, label = seen
            t, box = r["throw"], int(r["target_box"])
            (hit_l if r["throw_success"] else miss_l).append(label)
            if not r["throw_success"]:
                short.append(float(np.linalg.norm(targets[box][:2] - rel.position[:2])
                                   - np.linalg.norm(p_hat[:2] - rel.position[:2])))
            if _greedy(r):
                offsets.append(t["speed_xy"] - t["physics_speed_xy"])
                errors.append(abs(t["speed_xy"] - label - rel.horizontal_speed))  # |v_hat(p-hat) - v_hat(target)|
                true_error = _true_landing_error(r, rel, g)
                if true_error is not None:
                    true_errors.append(true_error)
        out.append(LabelWindow(
            first=int(chunk[0]["step"]), last=int(chunk[-1]["step"]), throws=len(hit_l) + len(miss_l),
            hits=len(hit_l), label_hits_median=_stat(np.median, hit_l), label_hits_mean=_stat(np.mean, hit_l),
            label_misses_median=_stat(np.median, miss_l), label_misses_mean=_stat(np.mean, miss_l),
            misses_short_median=_stat(np.median, short),
            greedy_throws=len(offsets), greedy_offset_mean=_stat(np.mean, offsets),
            greedy_landing_error_median=_stat(np.median, errors), greedy_true_throws=len(true_errors),
            greedy_true_landing_error_median=_stat(np.median, true_errors)))
    return out


@dataclass(frozen=True)
class GraspBin:
    """The observed throws of one object whose grasp lay ``near``..``far`` m (horizontally, in the object's
    frame) from its centre of mass (simulator truth). hit_rate: the fraction that landed in the target box;
    labels (m/s) as in ``LabelWindow``; greedy_offset_mean: the mean v - v_hat(target) of the greedy ones (what
    the method added to physics at these grasps); greedy_true_throws / greedy_true_landing_error_median: the
    greedy ones with the simulator's true crossing logged, and their median landing error (m/s, as in
    ``LabelWindow``). in_box / label_in_box_mean: the throws the landing detector saw in a box, and the mean of
    their labels at that box's target (what a run with ``--off-box-label none`` and ``--landing-estimate box``,
    the defaults, trains the residual on: off-box throws carry no label). true_labels / label_true_mean: the
    throws with the simulator's true crossing logged, and the mean of v - v_hat(crossing) over them (the residual
    each throw needed, off-box throws included: what an unbiased label would average to); label_in_box_se and
    label_true_se their standard errors. None where the count is 0 (a standard error: below 2)."""

    object: str
    near: float
    far: float
    throws: int
    hit_rate: float | None
    label_hits_median: float | None
    label_misses_median: float | None
    greedy_offset_mean: float | None
    greedy_true_throws: int = 0
    greedy_true_landing_error_median: float | None = None
    in_box: int = 0
    label_in_box_mean: float | None = None
    true_labels: int = 0
    label_true_mean: float | None = None
    label_in_box_se: float | None = None  # standard errors of the two means (None below 2 throws)
    label_true_se: float | None = None


GRASP_BIN_EDGES = (0.0, 0.03, 0.06, 0.10, float("inf"))  # m from the centre of mass (docs/RESULTS.md's bins)
#: m, signed offset along one axis of the object's frame from its centre of mass (``labels_by_grasp``'s ``axis``)
GRASP_AXIS_EDGES = (-float("inf"), -0.10, -0.06, -0.03, 0.0, 0.03, 0.06, 0.10, float("inf"))
#: ``--grasp-axis``: the object-frame axis a signed grasp table bins along
GRASP_AXES = {"x": 0, "y": 1, "z": 2}


def object_centre_of_mass(name) -> np.ndarray | None:
    """The centre of mass (m, object frame) that ``truth.grasp_in_object`` of an object called ``name`` is measured
    against: a named shape's, zero for a URDF object (its grasps are logged from its centre of mass,
    ``drivers.pybullet.cell.SimCell.point_in_object``), None for no object or an unknown name."""
    if name is None:
        return None
    if str(name).endswith(".urdf"):
        return np.zeros(3)
    shape = SHAPES.get(name)
    return None if shape is None else np.asarray(shape.center_of_mass)


def grasp_bin(grasp_in_object, centre_of_mass, edges=GRASP_BIN_EDGES, axis: int | None = None) -> int | None:
    """The bin (index into ``edges``, m) of a grasp's distance from the object's centre of mass in the object's x-y
    plane (``axis`` None), or of its signed offset from the centre of mass along object-frame axis ``axis``
    (0, 1, 2: x, y, z); None outside the edges."""
    off = np.asarray(grasp_in_object, float) - np.asarray(centre_of_mass, float)
    d = float(np.linalg.norm(off[:2])) if axis is None else float(off[axis])
    k = int(np.searchsorted(np.asarray(edges, float), d, side="right")) - 1
    return k if 0 <= k < len(edges) - 1 else None


def labels_by_grasp(records: list[dict], targets: np.ndarray, c_d: float, c_h: float, g: float,
                    centres_of_mass: dict[str, np.ndarray], edges=None, axis: int | None = None) -> list[GraspBin]:
    """The labels of the observed throws binned by where the fingers held the object: the distance (m) of
    ``truth.grasp_in_object`` from the object's centre of mass in its x-y plane (``axis`` None; ``edges`` default
    ``GRASP_BIN_EDGES``), or its signed offset from it along object-frame axis ``axis`` (0, 1, 2; default edges
    ``GRASP_AXIS_EDGES``), which tells the two sides of the centre of mass apart: a hammer held on its handle and
    one held on its head are the same distance bin but not the same throw. It says what a residual must learn per
    grasp: where physics lands one kind of grasp short, the labels there are large. Objects without a centre of
    mass in ``centres_of_mass`` are skipped."""
    if axis not in (None, 0, 1, 2):
        raise ValueError(f"grasp axis must be None (distance) or 0, 1, 2 (x, y, z of the object's frame), got {axis!r}")
    edges = np.asarray((GRASP_BIN_EDGES if axis is None else GRASP_AXIS_EDGES) if edges is None else edges, float)
    if edges.ndim != 1 or len(edges) < 2 or np.any(np.diff(edges) <= 0) or (axis is None and edges[0] < 0):
        what = "increasing" if axis is not None else ">= 0 m and increasing"
        raise ValueError(f"grasp bin edges must be {what}, got {edges.tolist()}")
    targets = np.asarray(targets, dtype=float)
    release, rows = {}, {}
    for r in records:
        truth = r.get("truth") or {}
        name, gi = truth.get("object"), truth.get("grasp_in_object")
        if gi is None or name not in centres_of_mass:
            continue
        seen = _observed(r, targets, release, c_d, c_h, g)
        if seen is None:
            continue
        k = grasp_bin(gi, centres_of_mass[name], edges, axis)
        if k is not None:
            t, greedy, rel = r["throw"], _greedy(r), seen[0]
            box = (r.get("landing") or {}).get("box")
            offset = t["speed_xy"] - t["physics_speed_xy"] if greedy else None
            error = _true_landing_error(r, rel, g) if greedy else None
            rows.setdefault((name, k), []).append((bool(r["throw_success"]), seen[2], offset, error,
                                                   _label_at(r, rel, None if box is None else targets[int(box)], g),
                                                   _label_at(r, rel, truth.get("crossing_point"), g)))
    out = []
    for (name, k), v in sorted(rows.items()):
        hits = [row[1] for row in v if row[0]]
        misses = [row[1] for row in v if not row[0]]
        errors = [row[3] for row in v if row[3] is not None]
        in_box = [row[4] for row in v if row[4] is not None]
        true = [row[5] for row in v if row[5] is not None]
        out.append(GraspBin(name, float(edges[k]), float(edges[k + 1]), len(v), len(hits) / len(v),
                            _stat(np.median, hits), _stat(np.median, misses),
                            _stat(np.mean, [row[2] for row in v if row[2] is not None]),
                            len(errors), _stat(np.median, errors),
                            len(in_box), _stat(np.mean, in_box), len(true), _stat(np.mean, true),
                            _se(in_box), _se(true)))
    return out


@dataclass(frozen=True)
class TargetRow:
    """The greedy throws (greedy grasp, greedy speed) aimed at one target box. hit_rate: the fraction that landed
    in it; greedy_offset_mean: their mean v - v_hat(target) (m/s, what the method added to physics);
    true_labels / label_true_median: those with the simulator's true crossing of the box tops logged, and the
    median of v - v_hat(crossing) over them (m/s: the residual each throw needed; a greedy offset above it
    overshoots); off_box_long / off_box_short: the throws that came to rest in no box and came down beyond / short
    of the target, counts: by the simulator's truth where the log has it (at the crossing, else the rest point),
    else by the landing tracker's estimate. A long miss past the last boxes carries no throw label with
    ``--off-box-label none`` (the default), while a short one that falls into a nearer box is labelled there,
    faster: a residual trained on what the boxes catch drifts towards overshooting the farthest boxes. None where
    the count is 0."""

    box: int
    throws: int
    hit_rate: float | None
    greedy_offset_mean: float | None
    true_labels: int
    label_true_median: float | None
    off_box_long: int
    off_box_short: int


def labels_by_target(records: list[dict], targets: np.ndarray, c_d: float, c_h: float, g: float
                     ) -> list[TargetRow]:
    """``TargetRow`` per target box of the greedy throws in ``records`` (boxes without one are left out); targets,
    c_d, c_h, g as in ``throw_labels``."""
    targets = np.asarray(targets, dtype=float)
    release, rows = {}, {}
    for r in records:
        t = r.get("throw")
        if not t or not _greedy(r):
            continue
        box, rel, truth = int(r["target_box"]), _release(r, targets, release, c_d, c_h, g), r.get("truth") or {}
        if "box" in truth:  # the simulator's truth: where it came to rest, and where it crossed the box tops
            in_no_box, down = truth["box"] is None, truth.get("crossing_point") or truth.get("rest_point")
        else:  # the landing tracker's (a real cell)
            landing = r.get("landing") or {}
            in_no_box, down = landing.get("box") is None, landing.get("p_hat")
        side = None  # +1: came down beyond the target, -1: short of it (horizontal distance from the release)
        if in_no_box and down is not None:
            reach = np.linalg.norm(np.asarray(down, float)[:2] - rel.position[:2])
            side = 1 if reach > np.linalg.norm(targets[box][:2] - rel.position[:2]) else -1
        rows.setdefault(box, []).append((bool(r["throw_success"]), t["speed_xy"] - t["physics_speed_xy"],
                                         _label_at(r, rel, truth.get("crossing_point"), g), side))
    out = []
    for box, v in sorted(rows.items()):
        true = [row[2] for row in v if row[2] is not None]
        out.append(TargetRow(box, len(v), sum(row[0] for row in v) / len(v), _stat(np.mean, [row[1] for row in v]),
                             len(true), _stat(np.median, true), sum(row[3] == 1 for row in v),
                             sum(row[3] == -1 for row in v)))
    return out


def _se(x: list[float]) -> float | None:
    return float(np.std(x, ddof=1) / np.sqrt(len(x))) if len(x) > 1 else None


def _label_at(r: dict, rel, point, g: float) -> float | None:
    """v - v_hat(``point``) of logged throw ``r`` released from ``rel``, or None (no point, or one no 45-degree
    flight reaches): the in-box label at the landed box's target, the true label at the simulator's crossing."""
    if point is None:
        return None
    try:
        return residual_label(r["throw"]["speed_xy"], rel.position, np.asarray(point, float), g)
    except PlanningError:
        return None


def throw_label_report(records: list[dict], cell, window: int = 500, first_step: int = 0,
                       last_step: int | None = None, grasp_axis: str | None = None) -> dict:
    """``throw_labels`` and ``labels_by_grasp`` (over steps ``first_step``..``last_step``, inclusive; None: to the
    last) for a run logged in ``cell`` (a ``tossingbot.cell.config`` cell), JSON-ready; with ``grasp_axis`` ("x",
    "y" or "z") also ``labels_by_grasp`` along that axis of the object's frame ("by_grasp_axis")."""
    if grasp_axis is not None and grasp_axis not in GRASP_AXES:
        raise ValueError(f"grasp axis must be one of {tuple(GRASP_AXES)}, got {grasp_axis!r}")
    if not records:
        raise ValueError("the run's log has no steps")
    if last_step is not None and last_step < first_step:
        raise ValueError(f"the grasp table's last step {last_step} is before its first {first_step}")
    args = (cell.boxes.targets, cell.release.c_d, cell.release.c_h, cell.release.gravity)
    rows = throw_labels(records, *args, window)
    chosen = [r for r in records if r["step"] >= first_step and (last_step is None or r["step"] <= last_step)]
    if not chosen:
        raise ValueError(f"no logged step in the grasp table's steps {first_step}.."
                         f"{'the last' if last_step is None else last_step} (the log holds steps "
                         f"{records[0]['step']}..{records[-1]['step']})")
    names = {str((r.get("truth") or {}).get("object")) for r in chosen}
    coms = {name: com for name in names | set(SHAPES) if (com := object_centre_of_mass(name)) is not None}
    grasps = labels_by_grasp(chosen, *args, coms)
    out = {"method": records[0].get("method"), "steps": len(records), "window": window,
           "windows": [asdict(w) for w in rows], "by_grasp_from_step": first_step,
           "by_grasp_until_step": last_step, "by_grasp": [asdict(b) for b in grasps],
           "by_target": [asdict(b) for b in labels_by_target(chosen, *args)]}
    if grasp_axis is not None:
        along = labels_by_grasp(chosen, *args, coms, axis=GRASP_AXES[grasp_axis])
        out["grasp_axis"], out["by_grasp_axis"] = grasp_axis, [asdict(b) for b in along]
    return out


def format_throw_labels(name: str, rep: dict) -> str:
    """A plain-text table of ``throw_label_report``'s result."""
    def f(x: float | None) -> str:
        return "    -" if x is None else f"{x:+.2f}"

    lines = [f"{name}: {rep['method']}, {rep['steps']} steps; residual labels delta_bar (m/s) of observed throws",
             "  steps        throws  hits  hits: median  mean   misses: median  mean  short (m)   greedy: n  "
             "offset  landing err   true err (n)"]

    def e(x: float | None, n: int | None = None) -> str:
        return "    -" if x is None else f"{x:.2f}" + ("" if n is None else f" ({n})")

    for w in rep["windows"]:
        err = e(w["greedy_landing_error_median"])
        true_err = e(w.get("greedy_true_landing_error_median"), w.get("greedy_true_throws", 0))
        lines.append(f"  {w['first']:5d}-{w['last']:<5d}  {w['throws']:5d} {w['hits']:5d}        "
                     f"{f(w['label_hits_median'])} {f(w['label_hits_mean'])}          "
                     f"{f(w['label_misses_median'])} {f(w['label_misses_mean'])}     {f(w['misses_short_median'])}"
                     f"    {w['greedy_throws']:6d}   "
                     f"{f(w['greedy_offset_mean'])}     {err}        {true_err}")
    def true_err(b: dict) -> str:  # a grasp bin's median true landing error (throws)
        return e(b.get("greedy_true_landing_error_median"), b.get("greedy_true_throws", 0))

    def true_label(b: dict) -> str:  # a grasp bin's mean true label +- SE (throws)
        return f"{f(b.get('label_true_mean'))} +- {e(b.get('label_true_se'))} ({b.get('true_labels', 0)})"

    until = rep.get("by_grasp_until_step")
    span = f"{rep.get('by_grasp_from_step')}-{'' if until is None else until}"  # the grasp and target tables' steps
    if rep.get("by_grasp"):
        lines.append(f"  by the grasp's distance from the object's centre of mass (simulator truth), steps {span}:")
        lines.append("  object        grasp (cm)   throws  hit %   hits: median   misses: median   greedy offset"
                     "   true err (n)   in-box label mean +- SE (n)   true label mean +- SE (n)")
        for b in rep["by_grasp"]:
            far = "  " if b["far"] == float("inf") else f"{100 * b['far']:<2.0f}"
            lines.append(f"  {b['object']:<12}  {100 * b['near']:4.0f}-{far}      {b['throws']:6d}  "
                         f"{100 * b['hit_rate']:5.1f}          {f(b['label_hits_median'])}            "
                         f"{f(b['label_misses_median'])}           {f(b['greedy_offset_mean'])}"
                         f"           {true_err(b)}      {f(b.get('label_in_box_mean'))} +- "
                         f"{e(b.get('label_in_box_se'))} ({b.get('in_box', 0)})      {true_label(b)}")
    if rep.get("by_grasp_axis"):
        lines.append(f"  by the grasp's offset along the object's {rep['grasp_axis']} axis from its centre of mass "
                     f"(signed; simulator truth), steps {span}:")
        lines.append("  object        offset (cm)   throws  hit %   greedy offset   true err (n)   "
                     "true label mean +- SE (n)")

        def cm(x: float) -> str:
            return "..." if not np.isfinite(x) else f"{100 * x:+.0f}"

        for b in rep["by_grasp_axis"]:
            lines.append(f"  {b['object']:<12}  {cm(b['near']):>4} to {cm(b['far']):<4}  {b['throws']:6d}  "
                         f"{100 * b['hit_rate']:5.1f}           {f(b['greedy_offset_mean'])}"
                         f"           {true_err(b)}      {true_label(b)}")
    if rep.get("by_target"):
        lines.append(f"  greedy throws by target box, steps {span} (off the boxes: came to rest in none, by the "
                     "simulator's truth, else the tracker's):")
        lines.append("  box   throws  hit %   greedy offset   true label median (n)   off the boxes: long  short")
        for b in rep["by_target"]:
            lines.append(f"  {b['box']:3d}   {b['throws']:6d}  {100 * b['hit_rate']:5.1f}           "
                         f"{f(b['greedy_offset_mean'])}            {f(b['label_true_median'])} ({b['true_labels']})"
                         f"                  {b['off_box_long']:4d}   {b['off_box_short']:4d}")
    return "\n".join(lines)
