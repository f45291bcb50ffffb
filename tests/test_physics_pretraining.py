"""Regression-PoP's pre-training: the throwing head learns the physics controller's v_hat(d)."""

import numpy as np
import pytest
import torch

from tossingbot.learning.learner import Learner, TrainerConfig
from tossingbot.learning.model import build_model
from tossingbot.learning.pretraining import PhysicsPretraining, physics_labels, pretrain_on_physics, target_radii


def prepare(c, h):
    return np.concatenate([(c.transpose(2, 0, 1) / 255.0 - 0.5) / 0.25, ((h - 0.02) / 0.02)[None]]).astype(np.float32)


def scenes(n, rng, shape=(40, 48)):
    return [(rng.integers(0, 255, (*shape, 3), dtype=np.uint8), (rng.random(shape) * 0.05).astype(np.float32))
            for _ in range(n)]


def outputs(learner, heightmap, d):
    """Median throw output (m/s) over every pixel and rotation, for each conditioning distance in ``d``."""
    return np.array([np.median(learner.infer(*heightmap, float(x))[1]) for x in d])


def test_labels_are_the_physics_controller_and_cover_the_boxes(cell):
    lo, hi = target_radii(cell, 0.15)
    rho = np.hypot(cell.boxes.targets[:, 0], cell.boxes.targets[:, 1])
    assert lo <= rho.min() - 0.15 + 1e-9 or lo == pytest.approx(cell.release.c_d + 0.05)
    assert hi == pytest.approx(rho.max() + 0.15) and lo > cell.release.c_d
    d, v = physics_labels(cell, [1.0, 1.28])
    assert d == pytest.approx([1.0 - cell.release.c_d, 1.28 - cell.release.c_d])  # release on the target's azimuth
    assert v[1] > v[0] > 0


def test_pretraining_makes_the_throw_output_follow_d(cell):
    torch.manual_seed(0)
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    model = build_model("cpu", width=0.125, seed=0, num_rotations=16, rotation_span=2 * np.pi)  # its draws as tuned
    learner = Learner(model, prepare, TrainerConfig(precision="fp32"))
    rho = np.hypot(cell.boxes.targets[:, 0], cell.boxes.targets[:, 1])
    d_test, v_test = physics_labels(cell, np.linspace(rho.min(), rho.max(), 5))  # the boxes' distances
    test_scene = scenes(1, np.random.default_rng(99))[0]  # not one of the training heightmaps
    before = outputs(learner, test_scene, d_test)
    assert np.allclose(before, 0.0)  # a fresh throwing head outputs 0 (zero-initialised last layer)
    summary = pretrain_on_physics(learner, scenes(3, rng), cell, PhysicsPretraining(updates=300, seed=0))
    after = outputs(learner, test_scene, d_test)
    # the output rises with d as v_hat does, and sits near v_hat over the whole range
    assert np.all(np.diff(after) > 0), after
    assert np.max(np.abs(after - v_test)) < 0.15, (after, v_test)
    assert summary["loss_last_10pct"] < 0.1 * summary["loss_first"]
    # the online phase is untouched: its step count and the paper's learning rate
    assert learner.steps == 0 and all(g["lr"] == 1e-4 for g in learner.opt.param_groups)


def test_bad_settings_name_the_value():
    with pytest.raises(ValueError, match="updates"):
        PhysicsPretraining(updates=0)
    with pytest.raises(ValueError, match="lr"):
        PhysicsPretraining(lr=float("nan"))
    with pytest.raises(ValueError, match="at least one heightmap"):
        pretrain_on_physics(None, [], None)
