"""The paper's test-mode table from a run's step records: grasp and throw success, overall and per object."""

from __future__ import annotations

import numpy as np


def summarize(records: list[dict]) -> dict:
    """Grasp and throw success overall and per object (simulator truth names the grasped object)."""
    out = {"steps": len(records), "grasp_success": float(np.mean([r["grasp_success"] for r in records])),
           "throw_success": float(np.mean([r["throw_success"] for r in records])),
           "throw_success_given_grasp": float(np.mean([r["throw_success"] for r in records if r["grasp_success"]]))
           if any(r["grasp_success"] for r in records) else None, "per_object": {}}
    names = {(r.get("truth") or {}).get("object") for r in records if r["grasp_success"]} - {None}
    for n in sorted(names):
        rs = [r for r in records if r["grasp_success"] and (r.get("truth") or {}).get("object") == n]
        out["per_object"][n] = {"throws": len(rs), "throw_success": float(np.mean([r["throw_success"] for r in rs]))}
    return out

