"""Epsilon-greedy choices of Algorithm 1: the exploration schedule, the grasp and the target box.

Plain functions. Maps are (R, H, W) over R rotations of the heightmap. Throws are chosen by the method
(``tossingbot.learning.methods.Method.throw_speed``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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


def choose_target(box_counts: list[int] | np.ndarray, rng: np.random.Generator) -> int:
    """Stow evenly: a box with the fewest objects so far (ties broken at random)."""
    c = np.asarray(box_counts)
    least = np.flatnonzero(c == c.min())
    return int(rng.choice(least))
