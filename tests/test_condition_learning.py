"""A learning test of the conditioning: where whether a grasp succeeds depends on the target.

The world (``tests.hammer_world``): the synthetic hammer, the simulated cell's 12 boxes in two rings (near ring
v_hat 1.14 m/s, far ring 1.63 m/s, radially in line), ballistics, no physics engine. A hammer held more than 6 cm
from its centre of mass along the handle slips in the fingers when released faster than 1.4 m/s and leaves them
0.45 m/s slower: thrown at the far ring it comes down in the near ring's box in line with its target, thrown at the
near ring it hits. Held nearer the centre of mass it hits every box. So a far-end grasp succeeds for a near-ring
target and fails for a far-ring one, and the grasping head, whose label is the throw's success at the target,
should rate it high at the near ring's v_hat and low at the far ring's.

Every step: a target box (stow evenly), a random grasp on the axis across the handle (every rotation of the model
that holds), the physics throw (Residual-physics' labels, no explored throws: what is learned here is the grasp),
the labels by ``tossingbot.learning.labels.label_step`` with the run's rules, the sample into the replay buffer,
and two SGD updates of the run's ``Learner`` on prioritised samples.

The assertion: with ``CONDITIONED`` within 400 steps (800 updates) the grasping head's mean probability for the
far-end grasps (every rotation that holds them, test mode) at the near ring's v_hat exceeds that at the far
ring's by more than 0.3, while centre grasps stay rated above 0.7 at both.

What it guards (seeds 0 and 1, 2026-12-25; ``python -m tests.test_condition_learning [ARM ...] [seed=N ...]``):
- ``CONDITIONED`` (``head_condition`` "after-norm", ``condition_scaling`` "cell"): near minus far +0.96, +0.94:
  passes.
- ``grasp_condition`` "landing" (the grasping head trained at the landing's v_hat, as before 2026-12-18: a far-ring
  failure lands in a near-ring box and is learned there): -0.00, -0.12: fails. This is the conditioning fix of
  2026-12-18 that the residual's learning test (``tests/test_residual_learning.py``) cannot see.
- ``head_condition`` "concat" (the paper's concatenation, the default, through the first block's batch norm, which
  removes a per-sample constant when a batch holds one sample): +0.01, +0.08 (and +0.01 at 1,500 steps, seed 0):
  fails. With it no learning test can see the grasp-condition fix: in training the heads do not see the condition.
- ``condition_scaling`` "none" (the default: the heads see v_hat itself, 1.14 or 1.63 m/s, nearly a constant):
  -0.00, +0.05 (+0.11 at 1,500 steps, seed 0): fails.
"""

from __future__ import annotations

import sys

import numpy as np
import torch

from tests.hammer_world import (
    COM_U,
    World,
    command_line,
    fresh_learner,
    hammer,
    holding_rotations,
    label_throw,
    store_and_train,
)
from tossingbot.learning.exploration import choose_target
from tossingbot.learning.learner import Learner

SLIP_SPEED = 1.4  # m/s: a far-end grasp slips when released faster than this
SLIP_LOSS = 0.45  # m/s it then loses: a far-ring throw comes down in the near ring
SLIP_FROM = 0.06  # m from the centre of mass along the axis: grasps beyond it slip
STEPS, UPDATES_PER_STEP = 400, 2
CONDITIONED = {"head_condition": "after-norm", "condition_scaling": "cell"}


def slip(u: float, speed: float) -> float:
    """The speed (m/s) a grasp ``u`` m along the axis loses when released at |v_xy| = ``speed`` m/s."""
    return SLIP_LOSS if abs(u - COM_U) > SLIP_FROM and speed > SLIP_SPEED else 0.0


def grasp_probabilities(learner: Learner, x: torch.Tensor, condition: float, rotations: list[int],
                        pixels: list[tuple[int, int]]) -> float:
    """The mean grasp probability at ``pixels`` over ``rotations`` (test mode, as ``Learner.infer`` reads a
    rotation: the mean of the rotations of its grasp when they are paired)."""
    model = learner.model
    model.eval()
    rows, cols = (torch.tensor([p[k] for p in pixels]) for k in (0, 1))
    with torch.no_grad():
        out = [model.forward_maps(x, condition, learner.rotations_of(r)).grasp_prob[:, rows, cols].mean(0)
               for r in rotations]
    return float(torch.stack(out).mean())


def learn(steps: int = STEPS, seed: int = 0, updates_per_step: int = UPDATES_PER_STEP, **overrides) -> dict:
    """Train a fresh model of ``RunSettings(**overrides)`` for ``steps`` steps; returns the far-end and centre
    grasps' mean probabilities at the near and the far ring's condition."""
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    world = World()
    learner, method, rules, replay = fresh_learner(world, seed, **overrides)
    rng = np.random.default_rng(seed)
    color, height, grasps = hammer()
    x = learner._input(color, height)
    held = holding_rotations(learner.model.angles())
    counts = [0] * len(world.targets)
    for _ in range(steps):
        box = choose_target(counts, rng)
        rel = world.releases[box]
        c_target = method.condition(rel.horizontal_speed, float(np.linalg.norm(world.targets[box, :2]
                                                                                 - rel.position[:2])))
        i, j, u = grasps[int(rng.integers(len(grasps)))]
        r = held[int(rng.integers(len(held)))]
        speed = rel.horizontal_speed
        landed, in_box = world.land(box, speed, slip(u, speed))
        p_hat = np.array([landed[0], landed[1], world.targets[in_box, 2]]) if in_box is not None else landed
        counts[box] += in_box == box
        labels = label_throw(method, rules, world, box, c_target, speed, False, in_box, p_hat, landed)
        store_and_train(learner, replay, labels, color, height, r, i, j, updates_per_step)
    rings = {"near": world.releases[0], "far": world.releases[6]}  # box 6 is in line with box 0, one ring out
    far = [(i, j) for i, j, u in grasps if abs(u - COM_U) > SLIP_FROM + 0.01]
    centre = [(i, j) for i, j, u in grasps if abs(u - COM_U) <= 0.03]
    out = {}
    for name, px in (("far", far), ("centre", centre)):
        out[name] = {ring: grasp_probabilities(learner, x, method.condition(rel.horizontal_speed, 0.0), held, px)
                     for ring, rel in rings.items()}
    return out


def test_the_grasping_head_learns_that_a_far_end_grasp_holds_for_the_near_ring_only():
    res = learn(**CONDITIONED)
    assert res["far"]["near"] - res["far"]["far"] > 0.3, res
    assert min(res["centre"].values()) > 0.7, res  # grasps near the centre of mass hit every box


if __name__ == "__main__":  # the test's arms
    arms = {"conditioned": CONDITIONED, "grasp_condition=landing": {**CONDITIONED, "grasp_condition": "landing"},
            "head_condition=concat": {**CONDITIONED, "head_condition": "concat"},
            "condition_scaling=none": {**CONDITIONED, "condition_scaling": "none"}, "defaults": {}}
    names, seeds, steps = command_line(sys.argv[1:], arms, STEPS)
    for name in names:
        for seed in seeds:
            res = learn(steps=steps, seed=seed, **arms[name])
            f, c = res["far"], res["centre"]
            print(f"{name:26s} seed {seed}: far-end grasps {f['near']:.2f} at the near ring, {f['far']:.2f} at the "
                  f"far ({f['near'] - f['far']:+.2f}); centre {c['near']:.2f}, {c['far']:.2f}", flush=True)
