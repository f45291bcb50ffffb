"""The paper's test-mode table from a run's step records: grasp and throw success, overall and per object, with
the throw judged two ways in the simulator: by the landing tracker (what the loop learns from, and all a real cell
has) and by the simulator's truth, and how often the two agree."""

from __future__ import annotations

import math

import numpy as np

AGREEMENT_WARNING = 0.97  # a run whose tracker agrees with the truth in fewer throws than this is flagged


def standard_error(p: float | None, n: int) -> float | None:
    """sqrt(p (1 - p) / n): the binomial standard error of a rate ``p`` measured over ``n`` trials."""
    return None if p is None or n == 0 else math.sqrt(p * (1.0 - p) / n)


def _truth_box(r: dict) -> int | None:
    return (r.get("truth") or {}).get("box")


def _judged(r: dict) -> bool:
    """A throw both judges saw: the tracker observed its landing and the simulator logged its truth."""
    return r.get("landing") is not None and r.get("truth") is not None


def _truth_success(r: dict) -> bool:
    return _judged(r) and _truth_box(r) is not None and _truth_box(r) == r["target_box"]


def summarize(records: list[dict]) -> dict:
    """Grasp and throw success overall and per object (simulator truth names the grasped object).

    Keys: ``steps``, ``grasp_success``, ``throw_success`` (the tracker's judgement, of steps; the loop's
    ``throw_success``), ``throw_success_given_grasp``, ``per_object``; and in the simulator (records with
    ``truth``): ``throw_success_truth`` (truth box == target box, of steps) and ``throw_success_truth_given_grasp``,
    ``throw_success_tracker`` (= ``throw_success``), ``judged_throws`` (throws with a landing and a truth),
    ``tracker_agreement`` (fraction of those whose tracked box, None = no box, is the truth's),
    ``success_agreement`` (fraction whose hit/miss judgements agree), ``tracker_disagreements`` (their steps),
    ``tracker_warning`` (True when ``tracker_agreement`` < ``AGREEMENT_WARNING``), and ``*_se`` standard errors
    (``standard_error``) beside the rates. Without truth (a real cell) those are None.

    ``per_object[name]``: ``throws`` (grasps that held it, by the truth's name) with their ``throw_success`` and
    ``throw_success_truth`` (None without throws); where the log names what each grasp went for (the step's
    ``grasp["object"]``, logged since 2026-12-22 in the simulator) also ``grasps``, ``grasp_success`` and its
    ``grasp_success_se``, and ``grasps_at_no_object`` counts the grasps that went for no object (else None).
    In the simulator (a truth that logs ``crossing_point``, since 2026-12-19) also ``dropped``: the throws whose object
    never came down through the boxes' top height after the open command (no crossing: it fell out of the fingers
    in the swing, below that height, or stayed in them), a failure of the grip, not of the release speed.
    ``precisions``: the arithmetic the steps were inferred in (``learner.precision``, logged since 2026-12-24), or
    None.
    """
    n = len(records)
    grasped = [r for r in records if r["grasp_success"]]
    out = {"steps": n, "grasp_success": float(np.mean([r["grasp_success"] for r in records])),
           "throw_success": float(np.mean([r["throw_success"] for r in records])),
           "throw_success_given_grasp": float(np.mean([r["throw_success"] for r in grasped])) if grasped else None,
           "per_object": {}}
    judged = [r for r in records if _judged(r)]
    has_truth = bool(judged)
    out["throw_success_tracker"] = out["throw_success"]
    out["throw_success_truth"] = float(np.mean([_truth_success(r) for r in records])) if has_truth else None
    out["throw_success_truth_given_grasp"] = (float(np.mean([_truth_success(r) for r in grasped]))
                                              if has_truth and grasped else None)
    out["judged_throws"] = len(judged)
    agree = [r["landing"]["box"] == _truth_box(r) for r in judged]
    out["tracker_agreement"] = float(np.mean(agree)) if judged else None
    out["success_agreement"] = (float(np.mean([(r["landing"]["box"] == r["target_box"]) == _truth_success(r)
                                               for r in judged])) if judged else None)
    out["tracker_disagreements"] = [{"step": r["step"], "target_box": r["target_box"],
                                     "tracked_box": r["landing"]["box"], "truth_box": _truth_box(r)}
                                    for r, a in zip(judged, agree, strict=True) if not a]
    out["tracker_warning"] = bool(judged) and out["tracker_agreement"] < AGREEMENT_WARNING
    for key, m in (("grasp_success", n), ("throw_success", n), ("throw_success_truth", n),
                   ("throw_success_given_grasp", len(grasped)), ("throw_success_truth_given_grasp", len(grasped)),
                   ("tracker_agreement", len(judged)), ("success_agreement", len(judged))):
        out[key + "_se"] = standard_error(out[key], m)
    # the arithmetic the steps were inferred in (logged since 2026-12-24): a test's grasps depend on it
    out["precisions"] = sorted({(r.get("learner") or {}).get("precision") for r in records} - {None}) or None
    aimed = [r for r in records if "object" in (r.get("grasp") or {})]  # logged since 2026-12-22
    out["grasps_at_no_object"] = sum(r["grasp"]["object"] is None for r in aimed) if aimed else None
    names = ({(r.get("truth") or {}).get("object") for r in grasped} | {r["grasp"]["object"] for r in aimed}) - {None}
    for name in sorted(names):
        entry = {}
        tries = [r for r in aimed if r["grasp"]["object"] == name]
        if tries:
            g = float(np.mean([r["grasp_success"] for r in tries]))
            entry.update(grasps=len(tries), grasp_success=g, grasp_success_se=standard_error(g, len(tries)))
        rs = [r for r in grasped if (r.get("truth") or {}).get("object") == name]
        entry["throws"] = len(rs)
        entry["throw_success"] = float(np.mean([r["throw_success"] for r in rs])) if rs else None
        entry["throw_success_truth"] = float(np.mean([_truth_success(r) for r in rs])) if rs else None
        logged = [r for r in rs if r.get("throw") and "crossing_point" in (r.get("truth") or {})]
        entry["dropped"] = sum(r["truth"]["crossing_point"] is None for r in logged) if logged else None
        out["per_object"][name] = entry
    return out


def success_lines(s: dict) -> list[str]:
    """The summary's throw figures for people: tracker and truth side by side, their agreement, and a WARNING
    line when the tracker disagrees with the truth in more than ``1 - AGREEMENT_WARNING`` of the throws."""

    def rate(key: str) -> str:
        v, se = s.get(key), s.get(key + "_se")
        return "-" if v is None else f"{100 * v:.1f} % (+- {100 * se:.1f})" if se is not None else f"{100 * v:.1f} %"

    lines = [f"throw success (of steps): tracker {rate('throw_success')}, simulator truth "
             f"{rate('throw_success_truth')}"]
    if s.get("tracker_agreement") is not None:
        lines.append(f"tracker vs truth: same box in {rate('tracker_agreement')} of {s['judged_throws']} throws, "
                     f"same hit/miss in {rate('success_agreement')}")
    if s.get("tracker_warning"):
        lines.append(f"WARNING: the landing tracker disagrees with the simulator's truth in "
                     f"{100 * (1 - s['tracker_agreement']):.1f} % of throws (more than "
                     f"{100 * (1 - AGREEMENT_WARNING):.0f} %): the tracker-judged figures and the throw labels are "
                     f"unreliable in this cell (`tossingbot check-cell`, `tossingbot bench landing --cell`)")
    return lines
