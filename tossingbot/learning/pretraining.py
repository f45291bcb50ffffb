"""Regression-PoP's pre-training: teach Regression's throwing head the physics controller's answer first.

The paper (Sec. VII-B) describes Regression-PoP as "a version of Regression that is pre-trained on release
velocity predictions v_hat made by the physics-based controller", and says no more. Here, before its first
step, the throwing head learns the map d -> v_hat(d) that the ballistic controller of Sec. IV-B computes:

- landing targets p are drawn over the cell's boxes (their radii from the robot base, widened by
  ``radius_margin`` on each side, so the unseen-location boxes fall inside too), at the boxes' height;
- for each, ``planning.ballistics.plan_release`` gives the release position r, the distance
  d = ||r_xy - p_xy|| (the network's conditioning for Regression) and v_hat = ||v_xy|| (the label);
- each update takes one heightmap of the cell and one of its rotations, ``distances_per_update``
  targets (a batch: the same image with different d, so every update sees v_hat change with d) and
  ``pixels_per_update`` random pixels, and regresses the throw output there on v_hat (Huber loss, the
  grasping head untouched), with the learner's optimiser.

Learning rate: the paper trains online at 1e-4 and gives none for the pre-training; at 1e-4 the head
learns only the mean v_hat in a few hundred updates, so the pre-training uses 1e-3 (``lr``) and the
online phase then continues at the paper's 1e-4. The summary a run writes (``pretraining.json``) compares
the head's output with v_hat over the boxes' distances (README, "Regression-PoP's pre-training"; a run's in
docs/RESULTS.md, "History").
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from planning.ballistics import plan_release
from tossingbot.cell.config import Cell


@dataclass(frozen=True)
class PhysicsPretraining:
    """Settings of Regression-PoP's pre-training. Lengths in m, learning rate per update."""

    updates: int = 500
    distances_per_update: int = 8  # targets (values of d) per update, a batch over the same heightmap
    pixels_per_update: int = 64  # random pixels whose throw output is regressed, per target
    lr: float = 1e-3  # the pre-training's learning rate (the online phase keeps the learner's own)
    radius_margin: float = 0.15  # m: targets range over the boxes' radii widened by this on each side
    seed: int = 0

    def __post_init__(self) -> None:
        for k in ("updates", "distances_per_update", "pixels_per_update"):
            v = getattr(self, k)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"PhysicsPretraining.{k} must be an integer >= 1, got {v!r}")
        for k in ("lr", "radius_margin"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"PhysicsPretraining.{k} must be finite and >= 0, got {v!r}")


def physics_labels(cell: Cell, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(d (m), v_hat (m/s)) of the physics controller for targets at ``radii`` (m) from the base axis, at the
    boxes' height (d depends on a target's radius only: the release point lies on its azimuth)."""
    rel_cfg, z = cell.release, float(cell.boxes.targets[0][2])
    d, v = [], []
    for rho in np.asarray(radii, dtype=float):
        rel = plan_release([rho, 0.0, z], rel_cfg.c_d, rel_cfg.c_h, rel_cfg.gravity)
        d.append(float(np.linalg.norm(np.array([rho, 0.0]) - rel.position[:2])))
        v.append(rel.horizontal_speed)
    return np.array(d), np.array(v)


def target_radii(cell: Cell, margin: float) -> tuple[float, float]:
    """The range of target radii (m) the pre-training draws from: the boxes' radii widened by ``margin``
    and kept beyond the release circle c_d (a throw needs its target outside it)."""
    rho = np.hypot(cell.boxes.targets[:, 0], cell.boxes.targets[:, 1])
    lo = max(float(rho.min()) - margin, cell.release.c_d + 0.05)
    return lo, float(rho.max()) + margin


def pretrain_on_physics(learner, heightmaps: list, cell: Cell,
                        cfg: PhysicsPretraining = PhysicsPretraining(), progress=None) -> dict:
    """Pre-train ``learner``'s throwing head on v_hat(d) (see the module docstring); returns a summary.

    ``heightmaps``: ``Heightmap``s (or (color, height) pairs) of the cell (at least one). The learner's optimiser
    runs at
    ``cfg.lr`` during the pre-training and is restored to its own rate afterwards; its step counter
    (``learner.steps``, the online updates) is not advanced.
    """
    if not heightmaps:
        raise ValueError("pretrain_on_physics needs at least one heightmap of the cell")
    rng = np.random.default_rng(cfg.seed)
    lo, hi = target_radii(cell, cfg.radius_margin)
    n_rot = learner.model.config.num_rotations
    h, w = heightmaps[0][1].shape
    saved = [g["lr"] for g in learner.opt.param_groups]
    for g in learner.opt.param_groups:
        g["lr"] = cfg.lr
    t0, losses = time.perf_counter(), []
    try:
        for k in range(cfg.updates):
            color, height = heightmaps[int(rng.integers(len(heightmaps)))][:2]
            d, v_hat = physics_labels(cell, rng.uniform(lo, hi, cfg.distances_per_update))
            rows = rng.integers(0, h, cfg.pixels_per_update)
            cols = rng.integers(0, w, cfg.pixels_per_update)
            losses.append(learner.throw_regression_step(color, height, int(rng.integers(n_rot)), d, rows, cols,
                                                        v_hat))
            if progress:
                progress(k + 1, cfg.updates, losses[-1])
    finally:
        for g, lr in zip(learner.opt.param_groups, saved, strict=True):
            g["lr"] = lr
    wall = time.perf_counter() - t0
    tail = losses[-max(1, len(losses) // 10):]
    return {"config": asdict(cfg), "target_radii": [lo, hi], "heightmaps": len(heightmaps),
            "loss_first": losses[0], "loss_last_10pct": float(np.mean(tail)), "wall_time": wall,
            "check": check_against_physics(learner, heightmaps[0], cell)}


def check_against_physics(learner, heightmap: tuple[np.ndarray, np.ndarray], cell: Cell, n: int = 5) -> list[dict]:
    """For ``n`` target radii over the boxes' range: d (m), v_hat (m/s) and the throwing head's output on
    ``heightmap`` (median and 5th/95th percentiles over every pixel and rotation, m/s)."""
    rho = np.hypot(cell.boxes.targets[:, 0], cell.boxes.targets[:, 1])
    d, v_hat = physics_labels(cell, np.linspace(rho.min(), rho.max(), n))
    out = []
    for dk, vk in zip(d, v_hat, strict=True):
        t = learner.infer(heightmap[0], heightmap[1], float(dk))[1]
        out.append({"d": float(dk), "v_hat": float(vk), "output_median": float(np.median(t)),
                    "output_p5": float(np.percentile(t, 5)), "output_p95": float(np.percentile(t, 95))})
    return out
