"""The label rules of Sec. VI: a step's grasp label, and the landing point a throw's label is computed at.

The throw label itself depends on the method (``tossingbot.learning.methods.Method.throw_label``); the
landing is observed by ``tossingbot.perception.landing.LandingTracker``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from tossingbot.perception.landing import Landing

GRASP_LABELS = ("throw", "gripper")
LANDING_ESTIMATES = ("box", "rest")


def check_grasp_labels(mode: str, explored_miss_mode: str = "throw") -> None:
    """ValueError naming the bad value and the choices unless both label modes are one of ``GRASP_LABELS``."""
    for name, v in (("grasp label", mode), ("explored-miss grasp label", explored_miss_mode)):
        if v not in GRASP_LABELS:
            raise ValueError(f"{name} must be one of {GRASP_LABELS}, got {v!r}")


def label_grasp(mode: str, holding: bool, throw_success: bool, throw_explored: bool = False,
                explored_miss_mode: str = "throw") -> int:
    """The grasp label y (0/1) of one step (Sec. VI).

    ``mode`` "throw": y = the throw landed in the target box (option 2, the paper's default); "gripper":
    y = the fingers hold something after the grasp (option 1). ``explored_miss_mode`` decides a throw
    that missed at an *explored* (random) speed under mode "throw": "throw" keeps the miss (y = 0, the
    paper's words read literally); "gripper" judges that grasp by the fingertip check instead, since a
    random speed's miss says nothing about the grasp (a variant, not the paper's stated method).
    """
    check_grasp_labels(mode, explored_miss_mode)
    if mode == "gripper" or (throw_explored and not throw_success and explored_miss_mode == "gripper"):
        return int(bool(holding))
    return int(bool(throw_success))


def check_landing_estimate(estimate: str) -> None:
    """ValueError naming the bad value and the choices unless ``estimate`` is one of ``LANDING_ESTIMATES``."""
    if estimate not in LANDING_ESTIMATES:
        raise ValueError(f"landing_estimate must be one of {LANDING_ESTIMATES}, got {estimate!r}")


def label_point(landing: Landing, targets: np.ndarray, estimate: str = "box") -> np.ndarray | None:
    """The landing point p-hat a throw's label is computed at (base frame, m), or None if not seen.

    ``targets``: (N, 3) the boxes' target points (m). ``estimate`` "box": a landing in box k is placed at that
    box's target ``targets[k]``, the paper's estimate ("detect which bin it landed in", Sec. VI), and
    ``landing.p_hat`` elsewhere. "rest": ``landing.p_hat`` everywhere, the object's rest point. In a box the
    rest point lies past where the object came down by how far it bounced and slid (biased outward along the
    throw, ``tossingbot.perception.landing.landing_accuracy``), so rest-point labels of hits ask for slower
    throws than the hits had: a residual trained on them drifts short (docs/RESULTS.md).
    """
    check_landing_estimate(estimate)
    if landing.p_hat is None:
        return None
    if estimate == "box" and landing.box is not None:
        return np.asarray(targets, dtype=float)[landing.box].copy()
    return np.asarray(landing.p_hat, dtype=float).copy()
