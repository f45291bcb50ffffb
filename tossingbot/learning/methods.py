"""The four methods of Sec. VII-B and the epsilon-greedy choice of grasps, throws and targets.

Plain functions. Maps are (R, H, W) over R rotations of the heightmap; speeds are horizontal release
speeds |v_xy| (m/s), the quantity the throwing module predicts.

- ``residual`` (Residual-physics, ours): |v_xy| = v_hat + delta, delta from the throwing head, which is
  conditioned on v_hat.
- ``physics`` (Physics-only): |v_xy| = v_hat, never explored; the grasping head is still learned (its
  throwing head is not trained).
- ``regression``: |v_xy| = the throwing head's output, conditioned on the xy distance d instead of v_hat.
- ``regression-pop``: Regression whose throwing head was first pre-trained to output v_hat (physics), by
  ``tossingbot.learning.pretraining`` before a fresh run's first step; online it acts and learns as ``regression``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

METHODS = ("residual", "physics", "regression", "regression-pop")


def check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {METHODS}")
    return method


def conditions_on_distance(method: str) -> bool:
    """True for the regression methods (the network sees d, not v_hat)."""
    return check_method(method).startswith("regression")


@dataclass(frozen=True)
class Exploration:
    """epsilon-greedy schedule: ``start`` annealed linearly to ``end`` over ``anneal_steps`` steps."""

    start: float = 0.5
    end: float = 0.1
    anneal_steps: int = 1000

    def __post_init__(self) -> None:
        if not (0 <= self.end <= self.start <= 1) or self.anneal_steps < 1:
            raise ValueError(f"need 0 <= end <= start <= 1 and anneal_steps >= 1, got {self}")

    def epsilon(self, step: int) -> float:
        f = min(max(step, 0) / self.anneal_steps, 1.0)
        return self.start + (self.end - self.start) * f


NO_EXPLORATION = Exploration(0.0, 0.0, 1)


def choose_grasp(grasp_prob: np.ndarray, epsilon: float, rng: np.random.Generator,
                 feasible: np.ndarray | None = None, explore: np.ndarray | None = None) -> tuple[int, int, int, bool]:
    """(rotation, row, col, explored): the best grasp over all rotations, or with probability ``epsilon`` a
    uniformly random grasp.

    ``feasible`` ((R, H, W) or (H, W) bool, optional) restricts both choices to grasps the primitive can
    execute (e.g. fingers clear of the bin walls); ``explore`` (same shapes) restricts the random choice
    further (e.g. to pixels where something is). An empty mask is ignored (the next wider one is used).
    """
    R, H, W = grasp_prob.shape

    def as_mask(m):
        m = None if m is None else np.broadcast_to(np.asarray(m, bool), (R, H, W))
        return m if m is not None and m.any() else None

    mask = as_mask(feasible)
    if rng.random() < epsilon:
        pool = as_mask(None if explore is None else (explore if mask is None else explore & mask))
        pool = mask if pool is None else pool
        if pool is not None:
            idx = np.flatnonzero(pool)
            r, i, j = np.unravel_index(int(idx[rng.integers(len(idx))]), (R, H, W))
            return int(r), int(i), int(j), True
        return int(rng.integers(R)), int(rng.integers(H)), int(rng.integers(W)), True
    scores = grasp_prob if mask is None else np.where(mask, grasp_prob, -np.inf)
    r, i, j = np.unravel_index(int(np.argmax(scores)), grasp_prob.shape)
    return int(r), int(i), int(j), False


def throw_speed(method: str, v_hat: float, throw_out: float, epsilon: float, rng: np.random.Generator,
                v_max: float) -> tuple[float, bool]:
    """(|v_xy| in m/s, explored). Exploration draws a random positive speed in (0.2 v_max, v_max].

    Physics-only never explores its throws: it has no throw to learn (a random throw would only waste a
    good grasp), so it always throws v_hat.
    """
    if check_method(method) == "physics":
        return float(np.clip(v_hat, 1e-3, v_max)), False
    if rng.random() < epsilon:
        return float(rng.uniform(0.2 * v_max, v_max)), True
    if method == "residual":
        v = v_hat + throw_out
    else:
        v = throw_out
    return float(np.clip(v, 1e-3, v_max)), False


def throw_label(method: str, executed_speed: float, v_hat_at_landing: float) -> float | None:
    """Ground-truth throw label for a throw with |v_xy| = ``executed_speed`` that landed where physics
    says |v_xy| = ``v_hat_at_landing`` lands: the residual delta_bar (Residual-physics) or the speed itself
    (regression methods, conditioned on the distance of the landing point). None for Physics-only, whose
    throwing head is unused: it trains no throw loss, so its replay priorities are its grasp losses alone."""
    method = check_method(method)
    if method == "physics":
        return None
    if method == "residual":
        return float(executed_speed - v_hat_at_landing)
    return float(executed_speed)


GRASP_LABELS = ("throw", "gripper")


def check_grasp_labels(mode: str, explored_miss_mode: str = "throw") -> None:
    """ValueError naming the bad value unless both label modes are one of ``GRASP_LABELS``."""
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


def choose_target(box_counts: list[int] | np.ndarray, rng: np.random.Generator) -> int:
    """Stow evenly: a box with the fewest objects so far (ties broken at random)."""
    c = np.asarray(box_counts)
    least = np.flatnonzero(c == c.min())
    return int(rng.choice(least))
