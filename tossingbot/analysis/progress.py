"""A training run's progress in windows of steps, from its log: how often the policy's own choices (not the
epsilon-greedy exploration) grasped and threw well, window by window.

The paper's Fig. 8 measure (``tossingbot.analysis.plots.paper_success_rate``) mixes exploration into the rate; these
figures separate it, so that a run's learning shows before exploration has annealed.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from tossingbot.analysis.plots import fig8_curve
from tossingbot.analysis.summary import standard_error


@dataclass(frozen=True)
class Window:
    """Steps ``first``..``last`` (inclusive, the log's step numbers) of one run.

    steps: logged steps in the window; failed: steps that logged an error (a protective stop, a grasp that
    could not be planned, a driver fault); they count as failed attempts, as in ``tossingbot eval``.
    greedy_grasps: grasps the network chose (not explored); greedy_grasp_success: their success rate.
    greedy_throws: throws after a successful greedy grasp whose release speed was not explored either;
    greedy_throw_success: the rate of those landing in the target box (the paper's throwing success: of
    grasps, as the tracker judged it); greedy_throw_success_truth: the same by the simulator's truth (the box the
    object came to rest in; None without truth). grasp_success / throw_success: over every step, exploration
    included. None where the count is 0. greedy_grasps_by_object: {object: [greedy grasps, of them held]} by
    the simulator's name of what each went for (``"none"``: no object near), where the log names it (since
    2026-12-22), else None.
    """

    first: int
    last: int
    steps: int
    failed: int
    greedy_grasps: int
    greedy_grasp_success: float | None
    greedy_throws: int
    greedy_throw_success: float | None
    greedy_throw_success_truth: float | None
    grasp_success: float | None
    throw_success: float | None
    greedy_grasps_by_object: dict[str, list[int]] | None = None


def _by_object(greedy: list[dict]) -> dict[str, list[int]] | None:
    """{object: [greedy grasps, held]} of the records whose grasp names its object; None if none does."""
    named = [r for r in greedy if "object" in (r.get("grasp") or {})]
    if not named:
        return None
    out: dict[str, list[int]] = {}
    for r in named:
        n_held = out.setdefault(r["grasp"]["object"] or "none", [0, 0])
        n_held[0] += 1
        n_held[1] += bool(r["grasp_success"])
    return dict(sorted(out.items()))


def _rate(x: list[bool]) -> float | None:
    return float(np.mean(x)) if x else None


def windows(records: list[dict], window: int = 200) -> list[Window]:
    """Split a run's step records into consecutive windows of ``window`` steps (the last may be shorter)."""
    if window < 1:
        raise ValueError(f"window must be >= 1 step, got {window}")
    out = []
    for i in range(0, len(records), window):
        chunk = records[i:i + window]
        # every attempt counts, errors included: the policy chose them
        greedy = [r for r in chunk if not (r.get("grasp") or {}).get("explored", False)]
        throws = [r for r in greedy if r["grasp_success"] and not (r.get("throw") or {}).get("explored", False)]
        out.append(Window(
            first=int(chunk[0]["step"]), last=int(chunk[-1]["step"]), steps=len(chunk),
            failed=sum(bool(r.get("error")) for r in chunk),
            greedy_grasps=len(greedy), greedy_grasp_success=_rate([bool(r["grasp_success"]) for r in greedy]),
            greedy_throws=len(throws), greedy_throw_success=_rate([bool(r["throw_success"]) for r in throws]),
            greedy_throw_success_truth=_rate([r["truth"].get("box") == r["target_box"] for r in throws
                                              if r.get("truth")]) if all(r.get("truth") for r in throws) else None,
            grasp_success=_rate([bool(r["grasp_success"]) for r in chunk]),
            throw_success=_rate([bool(r["throw_success"]) for r in chunk]),
            greedy_grasps_by_object=_by_object(greedy)))
    return out


def progress(records: list[dict], window: int = 200, j: int = 1000, until: int | None = None,
             since: int | None = None) -> dict:
    """The windows, plus the paper's Fig. 8 measure (throw successes over the last ``j`` attempts / ``j``; for a log
    that begins after step 0, over the attempts it holds until they are ``j``: ``plots.fig8_curve``) at the last
    step, and the run's method and length. ``until``: only the steps before it (runs compared at the same step
    count); ``since``: only the steps from it on (the windows then begin there, so runs whose logs begin
    at different steps, continued ones, are compared over the same windows). JSON-ready."""
    if until is not None:
        records = [r for r in records if r["step"] < until]
    if since is not None:
        records = [r for r in records if r["step"] >= since]
    if not records:
        raise ValueError("the run's log has no steps" + ("" if until is None and since is None else
                         f" in the steps asked for (from {since}, before {until})"))
    fig8 = fig8_curve(records, j)[1]  # a log that begins after step 0 (continued, or cut by since) has no ramp
    return {"method": records[0].get("method"), "steps": len(records), "from": since, "until": until,
            "window": window, "fig8_j": j,
            "fig8_throw_success": float(fig8[-1]),
            "updates": (records[-1].get("learner") or {}).get("train_steps"),
            "windows": [asdict(w) for w in windows(records, window)]}


def read_progress_windows(paths: list[str | Path]) -> list[dict]:
    """One run's windows from ``tossingbot progress --json`` files, in step order: the committed small form of a
    run whose log is gone. Several files are parts of the same run (its windows before and after a continuation,
    say); each must hold exactly one run. Raises ValueError naming the file for anything else."""
    out: list[dict] = []
    for path in paths:
        try:
            rep = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"{path}: not a readable progress JSON file ({e})") from e
        if not isinstance(rep, dict) or len(rep) != 1:
            n = len(rep) if isinstance(rep, dict) else "no"
            raise ValueError(f"{path}: a progress JSON file of one run is needed, this one holds {n} runs")
        (figures,) = rep.values()
        wins = figures.get("windows") if isinstance(figures, dict) else None
        if not wins or not all(isinstance(w, dict) and {"first", "last", "steps"} <= w.keys() for w in wins):
            raise ValueError(f"{path}: no windows (each with first, last and steps) in it")
        out.extend(wins)
    return sorted(out, key=lambda w: w["first"])


def format_progress(name: str, rep: dict) -> str:
    """A plain-text table of ``progress``'s result; the greedy rates with their binomial standard errors."""
    def pct(x: float | None) -> str:
        return "   -" if x is None else f"{100 * x:4.0f}"

    def pct_se(x: float | None, n: int) -> str:
        se = standard_error(x, n)
        return "   -     " if se is None else f"{100 * x:4.0f} +-{100 * se:3.0f}"

    cut = "".join(f" {k} {rep[k]}" for k in ("from", "until") if rep.get(k) is not None)
    lines = [f"{name}: {rep['method']}, {rep['steps']} steps{cut}, {rep['updates']} updates; Fig. 8 measure "
             f"(j = {rep['fig8_j']}) at the last step {rep['fig8_throw_success']:.3f}",
             "  steps        greedy grasp %         greedy throw % (of grasps; truth +- SE)   all grasp %  all throw %"
             "  errors"]
    for w in rep["windows"]:
        lines.append(f"  {w['first']:5d}-{w['last']:<5d}  {pct_se(w['greedy_grasp_success'], w['greedy_grasps'])} "
                     f"(n={w['greedy_grasps']:4d})   {pct(w['greedy_throw_success'])} (n={w['greedy_throws']:4d}; "
                     f"{pct_se(w.get('greedy_throw_success_truth'), w['greedy_throws'])})          "
                     f"{pct(w['grasp_success'])}         {pct(w['throw_success'])}      {w['failed']}")
        if w.get("greedy_grasps_by_object"):
            lines.append("               greedy grasp % by object: " + ", ".join(
                f"{name} {pct(held / n).strip()} (n={n})" for name, (n, held) in w["greedy_grasps_by_object"].items()))
    return "\n".join(lines)
