"""The model owner: one thread owns the network; inference and training threads are switched per request."""

import tempfile

import numpy as np
import pytest
import torch

from tossingbot.learning.learner import Learner, TrainerConfig, batch_statistics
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
        assert g.shape == t.shape == (8, 36, 44) and np.all((g >= 0) & (g <= 1))  # a new model: 8 rotations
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


def _scene(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 255, (36, 44, 3), dtype=np.uint8), rng.random((36, 44)).astype(np.float32) * 0.05


def _pixel_losses(model, x, rotation, row, col, condition, y, label, delta=1.0):
    """L_g and L_t at one pixel of one rotation, straight from the model (the reference for Learner.losses)."""
    import torch.nn.functional as F

    m = model.forward_rotation(x, condition, rotation)
    lg = F.cross_entropy(m.grasp_logits[:, row, col][None], torch.tensor([y]))
    return float(lg), float(F.huber_loss(m.throw[row, col], torch.tensor(label), delta=delta))


def test_the_grasp_loss_is_conditioned_on_the_target_and_the_throw_loss_on_the_landing():
    color, height = _scene(3)
    model = build_model("cpu", width=0.0625, seed=0, throw_output_init="xavier").eval()
    learner = Learner(model, prepare, TrainerConfig(precision="fp32"))
    s = Sample(color, height, 3, 10, 20, 1.5, 0, 0.6, throw_condition=2.4)
    x = learner._input(color, height)
    with torch.no_grad():
        _, lg, lt = learner.losses(s)
        lg_target, _ = _pixel_losses(model, x, 3, 10, 20, 1.5, 0, 0.6)
        _, lt_landing = _pixel_losses(model, x, 3, 10, 20, 2.4, 0, 0.6)
        _, lt_target = _pixel_losses(model, x, 3, 10, 20, 1.5, 0, 0.6)
    assert lg == pytest.approx(lg_target, rel=1e-5) and lt == pytest.approx(lt_landing, rel=1e-5)
    assert abs(lt_landing - lt_target) > 1e-4  # the two conditionings differ: the test can tell them apart
    # a sample stored before throw_condition existed trains both heads at its one condition
    with torch.no_grad():
        _, lg_old, lt_old = learner.losses(Sample(color, height, 3, 10, 20, 2.4, 0, 0.6))
    assert lt_old == pytest.approx(lt_landing, rel=1e-5) and lg_old != pytest.approx(lg_target, rel=1e-3)


def test_a_sample_without_a_grasp_label_trains_the_throw_only():
    """The explored-miss mode "none": a held object whose random-speed throw missed carries no L_g."""
    color, height = _scene(4)
    learner = Learner(build_model("cpu", width=0.0625, seed=0), prepare, TrainerConfig(precision="fp32"))
    total, lg, lt = learner.losses(Sample(color, height, 2, 8, 9, 1.5, None, 0.6, throw_condition=2.0))
    assert lg == 0.0 and lt > 0 and float(total.detach()) == pytest.approx(lt)
    out = learner.train_step(Sample(color, height, 2, 8, 9, 1.5, None, 0.6, throw_condition=2.0))
    assert out["loss_grasp"] == 0.0 and learner.steps == 1
    with pytest.raises(ValueError, match="carries no loss"):
        learner.losses(Sample(color, height, 2, 8, 9, 1.5, None, None))
    grasp_label_only = Learner(learner.model, prepare, TrainerConfig(precision="fp32", throw_loss="grasp-label"))
    with pytest.raises(ValueError, match="carries no loss"):
        grasp_label_only.losses(Sample(color, height, 2, 8, 9, 1.5, None, 0.6))


def test_paired_rotations_train_both_halves_of_a_grasp_and_infer_their_mean():
    color, height = _scene(5)
    model = build_model("cpu", width=0.0625, seed=0, throw_output_init="xavier", num_rotations=16,
                        rotation_span=2 * np.pi).eval()
    paired = Learner(model, prepare, TrainerConfig(precision="fp32", pair_rotations=True))
    single = Learner(model, prepare, TrainerConfig(precision="fp32"))
    s = Sample(color, height, 3, 10, 20, 1.5, 1, 0.6)
    x = paired._input(color, height)
    with torch.no_grad():
        _, lg, lt = paired.losses(s)
        ref = [_pixel_losses(model, x, r, 10, 20, 1.5, 1, 0.6) for r in (3, 11)]
        assert single.losses(s)[1] == pytest.approx(ref[0][0], rel=1e-5)
    assert lg == pytest.approx(ref[0][0] + ref[1][0], rel=1e-5) and lt == pytest.approx(ref[0][1] + ref[1][1], rel=1e-5)
    assert paired.rotations_of(3) == [3, 11] and paired.rotations_of(12) == [12, 4] and single.rotations_of(3) == [3]
    g, t = paired.infer(color, height, 1.5)
    g1, t1 = single.infer(color, height, 1.5)
    np.testing.assert_allclose(g[:8], g[8:], rtol=0, atol=0)
    np.testing.assert_allclose(g[3], (g1[3] + g1[11]) / 2, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(t[3], (t1[3] + t1[11]) / 2, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match=r"pair_rotations needs .* got 8 rotations"):
        Learner(build_model("cpu", width=0.0625, seed=0), prepare, TrainerConfig(pair_rotations=True))


def test_train_mode_batch_norm_at_inference_uses_the_batch_and_leaves_the_running_statistics():
    color, height = _scene(6)
    model = build_model("cpu", width=0.0625, seed=0)
    learner = Learner(model, prepare, TrainerConfig(precision="fp32"))
    learner.train_step(Sample(color, height, 2, 8, 9, 1.5, 1, 0.3))  # running statistics off their initial values
    buffers = {k: v.clone() for k, v in model.state_dict().items() if "running" in k or "num_batches" in k}
    g_eval, _ = learner.infer(color, height, 1.5)
    batch_stats = Learner(model, prepare, TrainerConfig(precision="fp32", bn_inference="train"))
    g_train, _ = batch_stats.infer(color, height, 1.5)
    assert np.abs(g_eval - g_train).max() > 1e-4
    for k, v in model.state_dict().items():
        if k in buffers:
            assert torch.equal(v, buffers[k]), k
    assert not model.training
    with pytest.raises(ValueError, match="bn_inference"):
        TrainerConfig(bn_inference="batch")


def test_the_replay_priority_weighs_the_throw_loss_by_throw_priority_and_the_gradient_does_not():
    """``throw_priority`` K: a sample's priority is L_g + K L_t; the update itself is the same for every K."""
    color, height = _scene(6)
    s = Sample(color, height, 3, 10, 20, 1.5, 1, 0.6)
    outs, weights = {}, {}
    for k in (1.0, 10.0):
        model = build_model("cpu", width=0.0625, seed=0, throw_output_init="xavier")
        learner = Learner(model, prepare, TrainerConfig(precision="fp32", throw_priority=k))
        outs[k] = learner.train_step(s)
        weights[k] = [v.detach().clone() for v in model.parameters()]
    for k, out in outs.items():
        assert out["loss_throw"] > 0 and out["priority"] == pytest.approx(out["loss_grasp"] + k * out["loss_throw"])
    assert outs[1.0]["priority"] == pytest.approx(outs[1.0]["loss"])  # K = 1: the loss, as before
    assert all(torch.equal(a, b) for a, b in zip(weights[1.0], weights[10.0], strict=True))
    for bad in (-0.5, float("inf"), True, "2"):
        with pytest.raises(ValueError, match="throw_priority must be a finite weight >= 0"):
            TrainerConfig(throw_priority=bad)


def test_the_throwing_head_learns_at_its_own_rate_and_the_rest_at_the_network_s():
    """``throw_lr``: one SGD step (no momentum, no decay) moves the throwing head by throw_lr x its gradient and
    every other parameter by lr x its gradient."""
    color, height = _scene(6)
    s = Sample(color, height, 3, 10, 20, 1.5, 1, 0.6)
    moved = {}
    for name, throw_lr in (("one", None), ("apart", 1e-2)):
        model = build_model("cpu", width=0.0625, seed=0, throw_output_init="xavier")
        learner = Learner(model, prepare, TrainerConfig(precision="fp32", lr=1e-3, throw_lr=throw_lr, momentum=0.0,
                                                        weight_decay=0.0))
        before = {k: v.detach().clone() for k, v in model.named_parameters()}
        learner.train_step(s)
        moved[name] = {k: (v.detach() - before[k]).abs().sum().item() for k, v in model.named_parameters()}
    head = [k for k in moved["one"] if k.startswith("throw_head.")]
    rest = [k for k in moved["one"] if not k.startswith("throw_head.") and moved["one"][k] > 0]
    assert head and rest
    for k in head:  # same gradient, 10 x the rate (within float rounding; channels-last kernels)
        assert moved["apart"][k] == pytest.approx(10 * moved["one"][k], rel=1e-3)
    for k in rest:
        assert moved["apart"][k] == pytest.approx(moved["one"][k], rel=1e-3)
    for bad in (0.0, -1e-3, float("nan"), True, "1e-3"):
        with pytest.raises(ValueError, match="throw_lr must be a finite learning rate > 0"):
            TrainerConfig(throw_lr=bad)
    with pytest.raises(ValueError, match=r"TrainerConfig.lr must be finite and >= 0, got nan"):
        TrainerConfig(lr=float("nan"))


def test_an_optimiser_state_loads_across_groupings_with_the_run_s_learning_rates():
    """A checkpoint of one parameter group (every run before throw_lr) resumes into a learner with the throwing
    head apart, and back: the momentum buffers follow their parameters, the rates are the new learner's."""
    color, height = _scene(7)
    s = Sample(color, height, 3, 10, 20, 1.5, 1, 0.6)
    one = Learner(build_model("cpu", width=0.0625, seed=0, throw_output_init="xavier"), prepare,
                  TrainerConfig(precision="fp32"))
    one.train_step(s)
    state = one.state_dict()
    apart = Learner(build_model("cpu", width=0.0625, seed=1, throw_output_init="xavier"), prepare,
                    TrainerConfig(precision="fp32", lr=2e-4, throw_lr=1e-3))
    apart.load_state_dict(state)
    assert [g["lr"] for g in apart.opt.param_groups] == [2e-4, 1e-3]
    for p_one, p_apart in zip(one.model.parameters(), apart.model.parameters(), strict=True):
        assert torch.equal(one.opt.state[p_one]["momentum_buffer"], apart.opt.state[p_apart]["momentum_buffer"])
    back = Learner(build_model("cpu", width=0.0625, seed=2, throw_output_init="xavier"), prepare,
                   TrainerConfig(precision="fp32"))
    back.load_state_dict(apart.state_dict())
    assert [g["lr"] for g in back.opt.param_groups] == [1e-4]
    back.train_step(s)  # and trains on
    from tossingbot.learning.learner import regrouped_optimizer_state

    head_only = torch.optim.SGD(one.model.throw_head.parameters(), lr=1e-4)
    with pytest.raises(ValueError, match=r"optimiser holds \d+ parameters, this network \d+"):
        regrouped_optimizer_state(state["optimizer"], head_only)


def test_heads_conditioned_after_batch_norm_learn_what_the_condition_says_and_concatenated_ones_do_not():
    """One update per sample (batch 1), labels that depend on the condition alone (-0.2 m/s at v_hat 1.14, +0.4 at
    1.63; the same picture and pixel). Batch norm in training mode removes the constant response of a concatenated
    condition image; only its response at the canvas borders reaches the loss, slowly: after 200 updates "concat"
    outputs the same at both conditions where "after-norm" has learned each (in training mode, what the loss sees,
    and, lagging by batch norm's running statistics, in test mode)."""
    color, height = _scene(7)
    x = torch.from_numpy(prepare(color, height))
    learned = {}
    for condition in ("concat", "after-norm"):
        torch.manual_seed(0)
        model = build_model("cpu", width=0.0625, seed=0, condition=condition)
        learner = Learner(model, prepare, TrainerConfig(precision="fp32", lr=1e-3))
        for k in range(200):
            c = (1.14, 1.63)[k % 2]
            learner.train_step(Sample(color, height, 0, 16, 20, c, 1, 0.4 if c > 1.5 else -0.2, throw_condition=c))
        with torch.no_grad(), batch_statistics(model):
            training = [float(model.forward_rotation(x, c, 0).throw[16, 20]) for c in (1.14, 1.63)]
        test = [float(learner.infer(color, height, c)[1][0, 16, 20]) for c in (1.14, 1.63)]
        learned[condition] = (training, test)
    (low, high), (test_low, test_high) = learned["after-norm"]
    assert abs(low + 0.2) < 0.15 and abs(high - 0.4) < 0.15 and test_high - test_low > 0.15, learned
    (low, high), _ = learned["concat"]
    assert abs(high - low) < 0.1, learned  # the reason for "after-norm"
    with pytest.raises(ValueError, match=r"condition must be one of \('concat', 'after-norm'\), got 'film'"):
        build_model("cpu", width=0.0625, condition="film")


def test_online_learning_trains_on_the_sample_given_and_restore_puts_the_network_back():
    """Test mode's online learning: ``learn`` is one update on that very sample (not a replay draw, and with
    background training off); ``restore`` puts back the weights, batch-norm statistics and step count."""
    color, height = _scene(6)
    owner = ModelOwner(Learner(build_model("cpu", width=0.0625, seed=0), prepare, TrainerConfig(precision="fp32")),
                       ReplayBuffer(tempfile.mkdtemp(), seed=0), train=False)
    try:
        owner.restore()  # nothing learned yet: nothing to put back
        g0, t0 = owner.infer(color, height, 1.5)
        failed = Sample(color, height, 2, 10, 20, 1.5, 0, None)  # a failed grasp: no throw label
        owner.store(failed)
        assert owner.stats()["train_steps"] == 0  # train=False: storing trains nothing
        out = owner.learn(failed)
        assert out is not None and out["loss_grasp"] > 0 and owner.stats()["train_steps"] == 1
        g1, _ = owner.infer(color, height, 1.5)
        assert g1[2, 10, 20] < g0[2, 10, 20] - 1e-4  # the failed grasp is now less likely
        assert owner.learn(Sample(color, height, 2, 10, 20, 1.5, None, None)) is None  # carries no loss
        assert owner.stats()["train_steps"] == 1
        owner.restore()
        g2, t2 = owner.infer(color, height, 1.5)
        assert owner.stats()["train_steps"] == 0
        np.testing.assert_array_equal(g2, g0)
        np.testing.assert_array_equal(t2, t0)
        owner.learn(failed)  # learning again starts from the same weights, and restores to them
        owner.restore()
        np.testing.assert_array_equal(owner.infer(color, height, 1.5)[0], g0)
    finally:
        owner.close()
