"""The label rules of Sec. VI: a step's grasp label, the landing point a throw's label is computed at, and the
conditioning scalar each head trains at; ``label_step`` applies them all to one step (the loop's ``execute``
and ``tests/test_residual_learning.py`` call it, so what the test learns from is what a run learns from).

The throw label itself depends on the method (``tossingbot.learning.methods.Method.throw_label``); the
landing is observed by ``tossingbot.perception.landing.LandingTracker``. Which labelled throws carry the throw
loss is the learner's ``TrainerConfig.throw_loss``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from planning.ballistics import horizontal_speed_for_landing
from planning.errors import PlanningError

if TYPE_CHECKING:
    from tossingbot.learning.methods import Method
    from tossingbot.perception.landing import Landing

GRASP_LABELS = ("throw", "gripper")
EXPLORED_MISS_LABELS = ("throw", "gripper", "none")
LANDING_ESTIMATES = ("box", "rest", "crossing")
OFF_BOX_LABELS = ("none", "rest", "crossing")
GRASP_CONDITIONS = ("target", "landing")


def check_grasp_labels(mode: str, explored_miss_mode: str = "throw") -> None:
    """ValueError naming the bad value and the choices unless ``mode`` is one of ``GRASP_LABELS`` and
    ``explored_miss_mode`` one of ``EXPLORED_MISS_LABELS``."""
    for name, v, choices in (("grasp label", mode, GRASP_LABELS),
                             ("explored-miss grasp label", explored_miss_mode, EXPLORED_MISS_LABELS)):
        if v not in choices:
            raise ValueError(f"{name} must be one of {choices}, got {v!r}")


def label_grasp(mode: str, holding: bool, throw_success: bool, throw_explored: bool = False,
                explored_miss_mode: str = "throw") -> int | None:
    """The grasp label y (0/1) of one step (Sec. VI), or None: the step carries no grasp loss.

    ``mode`` "throw": y = the throw landed in the target box (option 2, the paper's default); "gripper":
    y = the fingers hold something after the grasp (option 1). ``explored_miss_mode`` decides a held object
    whose throw missed at an *explored* (random) speed under mode "throw": "throw" keeps the miss (y = 0, the
    paper's words read literally); "gripper" judges that grasp by the fingertip check instead (y = 1: it
    held); "none" leaves the grasp out of L_g (None), since a random speed's miss says nothing about the grasp
    (both variants, not the paper's stated method).
    """
    check_grasp_labels(mode, explored_miss_mode)
    explored_miss = mode == "throw" and holding and throw_explored and not throw_success
    if explored_miss and explored_miss_mode == "none":
        return None
    if mode == "gripper" or (explored_miss and explored_miss_mode == "gripper"):
        return int(bool(holding))
    return int(bool(throw_success))


def check_landing_estimate(estimate: str) -> None:
    """ValueError naming the bad value and the choices unless ``estimate`` is one of ``LANDING_ESTIMATES``."""
    if estimate not in LANDING_ESTIMATES:
        raise ValueError(f"landing_estimate must be one of {LANDING_ESTIMATES}, got {estimate!r}")


def check_label_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    """ValueError naming the setting, the bad value and the choices unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


def landing_label_point(box: int | None, p_hat, targets: np.ndarray, estimate: str = "box") -> np.ndarray | None:
    """``label_point`` from a landing's box (index or None) and p_hat ((3,) m, or None: not seen)."""
    check_landing_estimate(estimate)
    if p_hat is None:
        return None
    if estimate in ("box", "crossing") and box is not None:  # "crossing" without one: the box's target
        return np.asarray(targets, dtype=float)[box].copy()
    return np.asarray(p_hat, dtype=float).copy()


def label_point(landing: Landing, targets: np.ndarray, estimate: str = "box") -> np.ndarray | None:
    """The landing point p-hat a throw's label is computed at (base frame, m), or None if not seen.

    ``targets``: (N, 3) the boxes' target points (m). ``estimate`` "box": a landing in box k (any box, the
    target or another) is placed at that box's target ``targets[k]``, the paper's estimate ("detect which bin it
    landed in", Sec. VI), and at ``landing.p_hat`` (the rest point) off the boxes. "rest": ``landing.p_hat``
    everywhere, the object's rest point. In a box the rest point lies past where the object came down by how far
    it bounced and slid (biased outward along the throw, ``tossingbot.perception.landing.landing_accuracy``), so
    rest-point labels of hits ask for slower throws than the hits had: a residual trained on them drifts short
    (docs/RESULTS.md). Off the boxes the rest point is biased the same way, by more (an object on the table
    slides and rolls): ``LabelRules.off_box_label`` decides whether such throws are labelled at all. "crossing":
    as "box" here; ``label_step`` places a landing where the fall frames saw it cross the target height when they
    did (``LandingTracker.crossing``).
    """
    return landing_label_point(landing.box, landing.p_hat, targets, estimate)


@dataclass(frozen=True)
class LabelRules:
    """How a step is labelled (the run settings of the same names, ``tossingbot.loop.settings.RunSettings``).

    grasp_label, explored_miss_label: ``label_grasp``'s ``mode`` and ``explored_miss_mode``.
    landing_estimate: ``label_point``'s ``estimate`` ("box", "rest" or "crossing": every landing the fall frames
        saw cross the target height is labelled there, in a box too; the others as "box").
    off_box_label: a throw that landed off the boxes: "none" (no throw label: its rest point is a biased estimate
        of where it came down; the default, docs/RESULTS.md says why), "crossing" (labelled where the fall frames
        see it cross the target height, ``LandingTracker.crossing``; no label where they do not) or "rest"
        (labelled at the rest point p_hat, what runs begun before 2026-12-18 did).
    grasp_condition: the grasping head's conditioning scalar: "target" (the step's target, what inference
        sees: the grasp label is throw success at the target) or "landing" (that of a labelled throw's landing
        point, as the throw label; what runs begun before 2026-12-18 did).
    """

    grasp_label: str = "throw"
    explored_miss_label: str = "throw"
    landing_estimate: str = "box"
    off_box_label: str = "none"
    grasp_condition: str = "target"

    def __post_init__(self) -> None:
        check_grasp_labels(self.grasp_label, self.explored_miss_label)
        check_landing_estimate(self.landing_estimate)
        check_label_choice("off_box_label", self.off_box_label, OFF_BOX_LABELS)
        check_label_choice("grasp_condition", self.grasp_condition, GRASP_CONDITIONS)

    def uses_crossing(self, landing_box: int | None) -> bool:
        """Whether a throw that landed in ``landing_box`` (None: in no box) is labelled at the fall frames'
        crossing when there is one (``landing_estimate`` or ``off_box_label`` "crossing")."""
        return self.landing_estimate == "crossing" or (landing_box is None and self.off_box_label == "crossing")


@dataclass(frozen=True)
class StepLabels:
    """The labels of one step (``label_step``).

    grasp_label: y (0/1), or None (no grasp loss). grasp_condition: the grasping head's scalar (m/s or m).
    throw_label: m/s, or None (no throw loss). throw_condition: the throwing head's scalar (that of the landing
    point for a labelled throw, else ``grasp_condition``). label_point: the landing estimate (3,) m per
    ``landing_estimate``, or the crossing (``off_box_label`` "crossing"; logged for every seen landing, labelled or
    not), or None (no landing seen).
    """

    grasp_label: int | None
    grasp_condition: float
    throw_label: float | None
    throw_condition: float
    label_point: np.ndarray | None = None


def label_step(method: Method, rules: LabelRules, *, target_condition: float, holding: bool,
               throw_success: bool = False, throw_explored: bool = False, executed_speed: float | None = None,
               landing_box: int | None = None, p_hat=None, targets=None, release_position=None,
               gravity: float = 9.81, crossing=None) -> StepLabels:
    """The labels of one step of Algorithm 1, from what the step observed.

    ``method``: the run's ``Method``; ``target_condition``: ``method.condition`` at the step's target (what
    inference was conditioned on); ``holding``: the fingers held something after the grasp; ``throw_success``:
    the throw landed in the target box; ``throw_explored``: its speed was a random (explored) one;
    ``executed_speed``: the throw's |v_xy| (m/s), None without a throw; ``landing_box``, ``p_hat``: the
    observed landing (box index or None; (3,) m or None: not seen); ``targets``: (N, 3) the boxes' target
    points (m); ``release_position``: (3,) m, the planned release; ``gravity``: m/s^2; ``crossing``: (3,) m,
    where the fall frames saw the object cross the target height (``LandingTracker.crossing``), or None.

    The throw label is ``method.throw_label(executed_speed, v_hat(label point))`` at the landing estimate of
    ``rules.landing_estimate`` (a landing in any box at that box's target with "box"; at ``crossing`` with
    "crossing" when there is one), conditioned on that
    point's ``method.condition``; none for a landing not seen, a landing off the boxes with
    ``rules.off_box_label`` "none" (or "crossing" without a ``crossing``; with one, the label is computed
    there, also when the object was not seen after it, e.g. it rolled off the table), a point no 45-degree flight
    from the release reaches, or a method that
    learns no throw.
    """
    y = label_grasp(rules.grasp_label, holding, throw_success, throw_explored, rules.explored_miss_label)
    c_target = float(target_condition)
    no_throw = StepLabels(y, c_target, None, c_target)
    if not holding or executed_speed is None:
        return no_throw
    if crossing is not None and rules.uses_crossing(landing_box):
        p_label = np.asarray(crossing, dtype=float).copy()  # seen coming down, wherever it went after
    elif p_hat is None:
        return no_throw
    else:
        p_label = landing_label_point(landing_box, p_hat, targets, rules.landing_estimate)
        if landing_box is None and rules.off_box_label != "rest":  # no unbiased estimate of where it came down
            return StepLabels(y, c_target, None, c_target, p_label)
    point = StepLabels(y, c_target, None, c_target, p_label)
    r_pos = np.asarray(release_position, dtype=float)
    try:
        v_hat_landing = horizontal_speed_for_landing(r_pos, p_label, gravity)
    except PlanningError:
        return point
    label = method.throw_label(float(executed_speed), v_hat_landing)
    if label is None:  # a method that learns no throw (Physics-only)
        return point
    c_throw = method.condition(v_hat_landing, float(np.linalg.norm(p_label[:2] - r_pos[:2])))
    c_grasp = c_throw if rules.grasp_condition == "landing" else c_target
    return StepLabels(y, c_grasp, float(label), c_throw, p_label)
