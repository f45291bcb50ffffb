"""The model owner: one thread owns the network; inference and training threads are switched per request."""

import tempfile

import numpy as np
import pytest
import torch

from tossingbot.learning.learner import Learner, TrainerConfig
from tossingbot.learning.model import build_model
from tossingbot.learning.owner import ModelOwner
from tossingbot.learning.replay import ReplayBuffer, Sample


def prepare(c, h):
    return np.concatenate([c.transpose(2, 0, 1) / 255.0, h[None]]).astype(np.float32)


def test_owner_infers_with_its_inference_threads_and_trains_with_its_training_threads():
    rng = np.random.default_rng(0)
    color = rng.integers(0, 255, (36, 44, 3), dtype=np.uint8)
    height = rng.random((36, 44)).astype(np.float32) * 0.05
    before = torch.get_num_threads()
    owner = ModelOwner(Learner(build_model("cpu", width=0.0625, seed=0), prepare, TrainerConfig()),
                       ReplayBuffer(tempfile.mkdtemp(), seed=0), train=True, max_train_steps=2, infer_threads=2,
                       train_threads=1)
    try:
        g, t = owner.infer(color, height, 1.5)
        assert g.shape == t.shape == (16, 36, 44) and np.all((g >= 0) & (g <= 1))
        assert owner.stats()["torch_threads"] == 1  # the owner thread is back to its training setting
        owner.store(Sample(color, height, 3, 10, 20, 1.5, 1, 0.1))
        owner.train_now(2)  # with the background training: two updates in all, then it stops
        stats = owner.stats()
        assert stats["train_steps"] == 2 and np.isfinite(stats["loss"])
    finally:
        owner.close()
        torch.set_num_threads(before)
    with pytest.raises(ValueError, match="infer_threads"):
        ModelOwner(None, None, infer_threads=0)


def test_precision_setting():
    from tossingbot.learning.learner import native_bf16, resolve_precision

    assert resolve_precision("fp32", "cpu") == "fp32" and resolve_precision("bf16", "cpu") == "bf16"
    assert resolve_precision("auto", "cpu") == ("bf16" if native_bf16("cpu") else "fp32")
    assert resolve_precision("auto", "cuda") == "fp32"  # the paper's precision on a GPU
    with pytest.raises(ValueError, match="precision"):
        TrainerConfig(precision="fp16")


@pytest.mark.parametrize("throw_loss, miss_has_throw_loss", [("all", True), ("grasp-label", False)])
def test_which_throws_carry_the_throw_loss(throw_loss, miss_has_throw_loss):
    """'grasp-label' is the paper's L_g + y_i L_t: a miss (y = 0) with an observed landing teaches grasping only."""
    rng = np.random.default_rng(1)
    color = rng.integers(0, 255, (36, 44, 3), dtype=np.uint8)
    height = rng.random((36, 44)).astype(np.float32) * 0.05
    learner = Learner(build_model("cpu", width=0.0625, seed=0), prepare, TrainerConfig(throw_loss=throw_loss,
                                                                                       precision="fp32"))
    hit, miss = (Sample(color, height, 3, 10, 20, 1.5, y, 0.6) for y in (1, 0))
    assert learner.losses(hit)[2] > 0  # a hit always trains the throwing head
    _, lg, lt = learner.losses(miss)
    assert lg > 0 and (lt > 0) == miss_has_throw_loss
    with pytest.raises(ValueError, match=r"throw_loss .* got 'hits'"):
        TrainerConfig(throw_loss="hits")


def test_the_huber_delta_bounds_the_pull_of_a_far_off_throw_label():
    """Past delta (m/s) the throw loss grows linearly: delta * (|error| - delta / 2), not error^2 / 2."""
    rng = np.random.default_rng(2)
    color = rng.integers(0, 255, (36, 44, 3), dtype=np.uint8)
    height = rng.random((36, 44)).astype(np.float32) * 0.05
    model = build_model("cpu", width=0.0625, seed=0)
    slip = Sample(color, height, 3, 10, 20, 1.5, 1, 0.6)  # a label 0.6 m/s from an untrained head's output
    _, _, lt_wide = Learner(model, prepare, TrainerConfig(huber_delta=1.0, precision="fp32")).losses(slip)
    _, _, lt_narrow = Learner(model, prepare, TrainerConfig(huber_delta=0.1, precision="fp32")).losses(slip)
    error = np.sqrt(2 * lt_wide)  # |error| < 1 m/s: the wide loss is quadratic there
    assert 0.1 < error < 1.0
    assert lt_narrow == pytest.approx(0.1 * (error - 0.05), rel=1e-4)
    for bad in (0.0, -1.0, float("nan"), True):
        with pytest.raises(ValueError, match="huber_delta must be a finite speed > 0 m/s"):
            TrainerConfig(huber_delta=bad)
