"""A learning test of the residual: where the throw's speed offset depends on where the object is grasped.

The world: one hammer (a 3 x 8 cm head, a 20 x 2.5 cm handle, its centre of mass 2 cm into the handle from the
head) drawn into a 64 x 80 heightmap at 5 mm; the simulated cell's 12 boxes, release constants and gravity
(``configs/sim.toml``); no physics engine. A grasp centred on the hammer's axis with the fingers across it holds;
the object then leaves the gripper with the executed release velocity scaled to |v_xy| - offset(u), where u is
the grasp's distance from the centre of mass along the axis: offset 0 within 3 cm of it, +0.6 m/s beyond 11 cm
(the far end of the handle; the simulator's hammers grasped 3-10 cm from the centre of mass lose 0.5-0.7 m/s,
docs/RESULTS.md). It lands by ballistics (``planning.ballistics.landing_point``); in a box if that point is in a
box's opening, else on the table, where its rest point lies 5 cm further along the throw (it slides); the fall
frames' estimate of where it crossed the box tops is that point with 1.5 cm of noise (used by the "crossing" label
rules only).

Every step: a target box (stow evenly), a random grasp on the axis across the handle (every rotation of the model
that holds), the method's epsilon-greedy speed from the network's output there (the loop's epsilon schedule),
the landing, and the labels by ``tossingbot.learning.labels.label_step`` with the run's label rules, the sample
into the replay buffer, and two SGD updates of the run's ``Learner`` on prioritised samples: the code a run
uses, built from ``RunSettings`` by the run's own functions (``trainer_config``, ``label_rules``,
``fresh_model_config``). Only the network is small (width 0.0625) and the grasp chosen at random, so that the
data do not depend on the grasp head.

The assertions: with the default settings, within 600 steps (1,200 updates) the greedy residual cuts the mean
landing error of grasps 11-17 cm from the centre of mass (every rotation that holds them, every box) by more than
half, and the mean residual of those grasps exceeds that of grasps within 3 cm of it by more than 0.2 m/s.

Why 600 steps (2026-12-22): at 300 the defaults passed on three of six seeds (below), so whether the test passed
was the seed's, and on another CPU (other floating-point kernels, so another trajectory from the same seed) it
failed on seed 0 (52 %, 0.10 m/s). At 600 steps the defaults pass on seeds 0-3 (far-end error 14, 31, 23, 43 %;
residual far - centre 0.47, 0.39, 0.50, 0.21 m/s), and reverted they fail: ``throw_loss`` "grasp-label" 58, 85 %;
0.14, 0.03 m/s over seeds 0-1; ``grasp_symmetry`` "none" 61 %, -0.01 m/s; the defaults before 2026-12-18 57 %,
0.09 m/s (seed 0). ``off_box_label`` "rest" passes at 600 steps (45, 42 %; 0.25, 0.36 m/s), so the test guards
the informative throw loss and the grasp symmetry, not the off-box label. The 300-step record follows.

What it guarded at 300 steps, measured by ``python -m tests.test_residual_learning [ARM ...] [seed=N ...]
[steps=N]`` (each arm one setting reverted; far-end error after / before, residual far - centre; seed 0 unless
said; 2026-12-19; ``STEPS`` was 300 then):
- the defaults (off-box throws left out of L_t): 23 %, 0.41 m/s: passes. Over seeds 1-5: 67, 12, 71, 74, 21 %;
  0.07, 0.52, 0.07, 0.02, 0.38 m/s: it fails on three of six seeds, so the margin is the seed's.
- ``off_box_label`` "crossing" (off-box throws at the fall frames' crossing): 40, 34, 38, 35, 28, 28 % over seeds
  0-5; 0.20, 0.24, 0.54, 0.30, 0.28, 0.38 m/s: below half on every seed, the residual difference thin on seed 0.
  ``landing_estimate`` "crossing" with it (every landing at its crossing): 16, 21, 16, 24, 66, 19 %. In the
  simulator on hammers the off-box crossing did worse than none (docs/RESULTS.md, 2026-12-19), so none stays
  the default.
- the defaults before 2026-12-18 (``throw_loss`` "grasp-label", ``off_box_label`` "rest", ``grasp_condition``
  "landing", ``grasp_symmetry`` "none", ``canvas_padding`` "zero"): 78 %, 0.03 m/s: fails.
- the informative labels, ``throw_loss`` "grasp-label" alone (hits only: a greedy hit labels the residual it
  was thrown with, and the misses train nothing): 67 %, 0.05 m/s: fails. This is the fix the test guards first.
- the grasp symmetry, ``grasp_symmetry`` "none" (16 rotations learned apart, each from half the samples): 89 %,
  -0.01 m/s: fails; "pair" (16 trained and read in pairs) 29 %, 0.35 m/s passes.
- ``off_box_label`` "rest" (off-box throws at their rest point, before 2026-12-18): 45 %, 0.14 m/s: the residual
  assertion fails.
- the throwing head's learning rate, ``throw_lr`` 1e-3 (the rest at 1e-4; 2026-12-20): 28, 12, 15, 17, 10, 30 %
  over seeds 0-5; 0.38, 0.33, 0.56, 0.41, 0.46, 0.49 m/s: passes on every seed. At the paper's 1e-4 for the whole
  network the residual is learned too slowly for the margin to be the rule; 1e-3 for the whole network did as
  well on seeds 0-3 (25, 47, 12, 21 %; 0.37, 0.25, 0.57, 0.44 m/s) but trains the grasping head ten times faster
  too.
- the replay priority's weight on the throw loss, ``throw_priority`` 10 and 30 (2026-12-20): 25, 32, 21, 57, 70,
  29 % and 30, 40, 12, 68, 63, 77 % over seeds 0-5; 0.42, 0.10, 0.42, 0.01, 0.06, 0.33 and 0.43, 0.17, 0.52, 0.02,
  0.16, 0.01 m/s: three and two of six pass, no better than the default's three.
- the heads conditioned after batch norm, ``head_condition`` "after-norm" (2026-12-20): 40, 49, 28, 78, 80, 64 %;
  0.36, 0.26, 0.26, 0.02, 0.07, 0.08 m/s: three of six, as the default (this world's offset depends on the grasp,
  not on v_hat).
- not guarded here (each passes when reverted alone): ``grasp_condition`` "landing" 25 %, 0.37 m/s (it changes
  only what the grasping head is trained at, which the random grasps here do not use); ``canvas_padding``
  "zero" 22 %, 0.33 m/s. The symmetry is also checked by ``tests/test_grasp_symmetry.py`` (r and r + 8 are one
  grasp) and ``tests/test_trainer.py`` (a paired label trains both), the conditioning by
  ``tests/test_trainer.py`` (the grasp loss at the target's condition, the throw loss at the landing's, in one
  pass).
- the heads seeing the condition, ``head_condition`` "after-norm" with ``condition_scaling`` "cell" (2026-12-25):
  74, 37, 46, 55 % over seeds 0-3; 0.00, 0.43, 0.30, 0.27 m/s; the centre grasps' error after 8-15 cm (the
  defaults: 6 and 5 cm at seeds 0-1, where their far-end error is 16 and 39 %): two of four pass. This world's
  offset does not depend on the target, and a head that sees the condition splits what it learns by it (the
  far-end grasps' far-ring throws come down in the near ring, so their hindsight labels are nearly all at the near
  ring's v_hat).
- the conditioning's own learning test is ``tests/test_condition_learning.py``: whether a grasp succeeds depends
  on the target there, and it guards the grasp-condition fix, with heads that see the condition.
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
from tossingbot.learning.exploration import Exploration, choose_target
from tossingbot.learning.learner import Learner

OFFSET = 0.6  # m/s lost at the far end of the handle
NEAR, FAR = 0.03, 0.11  # m from the centre of mass: no offset within NEAR, the full OFFSET beyond FAR
SLIDE = 0.05  # m an object landing on the table slides on along the throw
CROSSING_NOISE = 0.015  # m (x and y, sigma): the fall frames' crossing estimate (docs/BENCHMARKS.md: 1-2 cm median)
STEPS, UPDATES_PER_STEP = 600, 2


def offset(u: float) -> float:
    """The speed (m/s) the object loses against the executed |v_xy| when grasped ``u`` m along the axis."""
    return OFFSET * float(np.clip((abs(u - COM_U) - NEAR) / (FAR - NEAR), 0.0, 1.0))


def _outputs(learner: Learner, x: torch.Tensor, condition: float, rotations: list[int], pixels) -> np.ndarray:
    """The throwing head's output at ``pixels`` ((row, col) list) of each rotation, read as ``Learner.infer`` reads
    it (a rotation's maps are the mean over the rotations of its grasp when they are paired): (R, P)."""
    model = learner.model
    model.eval()
    rows, cols = (torch.tensor([p[k] for p in pixels]) for k in (0, 1))
    with torch.no_grad():
        out = []
        for r in rotations:
            same = learner.rotations_of(r)
            t = model.forward_maps(x, condition, same).throw[:, rows, cols]
            out.append(t.mean(0).numpy())
    return np.array(out)


def landing_errors(learner: Learner, world: World, x: torch.Tensor, rotations: list[int], grasps, method) -> float:
    """Mean landing error (m) of the greedy throws of ``grasps`` ((row, col, u)) at ``rotations``, every box."""
    errs = []
    for box, rel in enumerate(world.releases):
        cond = method.condition(rel.horizontal_speed, float(np.linalg.norm(world.targets[box, :2] - rel.position[:2])))
        out = _outputs(learner, x, cond, rotations, [(i, j) for i, j, _ in grasps])
        for k, (_, _, u) in enumerate(grasps):
            for r in range(len(rotations)):
                errs.append(world.error(box, method.greedy_speed(rel.horizontal_speed, float(out[r, k])), offset(u)))
    return float(np.mean(errs))


def learn(steps: int = STEPS, seed: int = 0, updates_per_step: int = UPDATES_PER_STEP, **overrides) -> dict:
    """Train a fresh model of ``RunSettings(**overrides)`` in the hammer world for ``steps`` steps; returns the
    greedy landing errors (m) of far-end and centre grasps before and after, and what was stored."""
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    world = World()
    learner, method, rules, replay = fresh_learner(world, seed, **overrides)
    model = learner.model
    rng = np.random.default_rng(seed)
    seen = np.random.default_rng(seed + 1000)  # the crossing estimate's noise, apart from the run's draws
    expl = Exploration()
    color, height, grasps = hammer()
    x = learner._input(color, height)
    held = holding_rotations(model.angles())
    far = [g for g in grasps if FAR <= abs(g[2] - COM_U) <= FAR + 0.06]
    centre = [g for g in grasps if abs(g[2] - COM_U) <= NEAR]
    v_max = 2.6  # m/s: about the simulated UR5's fastest horizontal release (PickAndThrow.v_xy_max)
    before = {"far": landing_errors(learner, world, x, held, far, method),
              "centre": landing_errors(learner, world, x, held, centre, method)}
    counts, stored, hits, labelled = [0] * len(world.targets), 0, 0, 0
    for k in range(steps):
        box = choose_target(counts, rng)
        rel = world.releases[box]
        d = float(np.linalg.norm(world.targets[box, :2] - rel.position[:2]))
        c_target = method.condition(rel.horizontal_speed, d)
        i, j, u = grasps[int(rng.integers(len(grasps)))]
        r = held[int(rng.integers(len(held)))]
        out = float(_outputs(learner, x, c_target, [r], [(i, j)])[0, 0])
        speed, explored = method.throw_speed(rel.horizontal_speed, out, expl.epsilon(k), rng, v_max)
        landed, in_box = world.land(box, speed, offset(u))
        p_hat = (np.array([landed[0], landed[1], world.targets[in_box, 2]]) if in_box is not None else
                 landed + SLIDE * np.append(rel.velocity[:2] / np.linalg.norm(rel.velocity[:2]), 0.0))
        crossing = landed + np.append(seen.normal(0.0, CROSSING_NOISE, 2), 0.0)
        success = in_box == box
        counts[box] += success
        labels = label_throw(method, rules, world, box, c_target, speed, explored, in_box, p_hat, crossing)
        hits += success
        if store_and_train(learner, replay, labels, color, height, r, i, j, updates_per_step):
            labelled += labels.throw_label is not None
            stored += 1
    after = {"far": landing_errors(learner, world, x, held, far, method),
             "centre": landing_errors(learner, world, x, held, centre, method)}
    c_mid = method.condition(world.releases[0].horizontal_speed, 0.0)  # v_hat of the near boxes
    residual = {name: float(_outputs(learner, x, c_mid, held, [(i, j) for i, j, _ in g]).mean())
                for name, g in (("far", far), ("centre", centre))}
    return {"before": before, "after": after, "residual": residual, "stored": stored, "labelled": labelled,
            "hits": hits, "updates": learner.steps, "rotations": len(model.angles()), "held": held}


def test_the_default_residual_learns_the_offset_of_far_end_grasps():
    res = learn()
    assert res["before"]["far"] > 0.2  # the offset is large: the physics speed lands far-end grasps > 20 cm short
    assert res["after"]["far"] < 0.5 * res["before"]["far"], res
    # the residual depends on the grasp: far-end grasps get more than centre ones (the offsets differ by 0.6 m/s)
    assert res["residual"]["far"] - res["residual"]["centre"] > 0.2, res


if __name__ == "__main__":  # the test's arms: the defaults, and each fix reverted by its setting
    arms = {"defaults": {}, "throw_loss=grasp-label": {"throw_loss": "grasp-label"},
            "grasp_symmetry=none": {"grasp_symmetry": "none"}, "grasp_symmetry=pair": {"grasp_symmetry": "pair"},
            "grasp_condition=landing": {"grasp_condition": "landing"},
            "off_box_label=rest": {"off_box_label": "rest"}, "canvas_padding=zero": {"canvas_padding": "zero"},
            "off_box_label=crossing": {"off_box_label": "crossing"}, "throw_lr=1e-3": {"throw_lr": 1e-3},
            "lr=1e-3": {"lr": 1e-3}, "throw_priority=10": {"throw_priority": 10.0},
            "throw_priority=30": {"throw_priority": 30.0},
            "head_condition=after-norm": {"head_condition": "after-norm"},
            "after-norm+cell": {"head_condition": "after-norm", "condition_scaling": "cell"},
            "concat": {"head_condition": "concat", "condition_scaling": "none"},
            "landing_estimate=crossing": {"off_box_label": "crossing", "landing_estimate": "crossing"},
            "today's defaults": {"throw_loss": "grasp-label", "grasp_symmetry": "none", "grasp_condition": "landing",
                                 "off_box_label": "rest", "canvas_padding": "zero"}}
    names, seeds, steps = command_line(sys.argv[1:], arms, STEPS)
    for name in names:
        for seed in seeds:
            res = learn(steps=steps, seed=seed, **arms[name])
            b, a, d = res["before"], res["after"], res["residual"]
            print(f"{name:24s} seed {seed}: far-end error {b['far']:.3f} -> {a['far']:.3f} m "
                  f"({a['far'] / b['far']:.0%}), "
                  f"centre {b['centre']:.3f} -> {a['centre']:.3f} m; residual far {d['far']:+.2f}, centre "
                  f"{d['centre']:+.2f} m/s; {res['stored']} stored, {res['labelled']} throw labels, {res['hits']} "
                  f"hits, {res['updates']} updates, {res['rotations']} rotations (held {res['held']})", flush=True)
