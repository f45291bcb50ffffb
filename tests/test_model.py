"""The network f(I, p) (Sec. VI) and its rotations: architecture, conventions, batching, gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from tossingbot.learning.layers import MaxPool, ResidualBlock, Upsample
from tossingbot.learning.model import (
    CPU_DEFAULT_WIDTH,
    ModelConfig,
    TossingNet,
    build_model,
    default_width,
    parameter_count,
)
from tossingbot.learning.rotations import (
    RotationGrid,
    _sample_index,
    canvas_size,
    rotate_from_canvas,
    rotate_to_canvas,
    rotation_angle,
)

TINY = 0.125  # width multiplier for tests that run the network: 8..64 hidden channels, k = 16
SMALL_HW = (36, 44)  # a small heightmap (rows, cols) for fast tests; canvas 56 x 56


PAPER_ROTATIONS = {"num_rotations": 16, "rotation_span": 2 * math.pi}  # the shipped weights' rotations


@pytest.fixture
def tiny_model() -> TossingNet:
    """A tiny model with the paper's 16 rotations over 360 deg (the shipped weights' layout)."""
    return build_model(width=TINY, seed=0, **PAPER_ROTATIONS)


def _heightmap(h: int, w: int, seed: int = 0, batch: int | None = None) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    shape = (4, h, w) if batch is None else (batch, 4, h, w)
    return torch.randn(*shape, generator=g)


# ---------------------------------------------------------------- rotations


def test_canvas_size_fits_every_rotation():
    assert canvas_size(140, 180) == 228
    assert canvas_size(140, 180) % 4 == 0
    n = canvas_size(140, 180)
    assert n / 2 > math.hypot(69.5, 89.5)  # the farthest pixel centre stays on the canvas at any angle
    # every heightmap pixel is sampled by some canvas pixel at every one of the 16 angles (nothing cropped
    # except what nearest-neighbour resampling drops anyway): for 90 deg multiples all of them
    for r in (0, 4, 8, 12):
        grid = RotationGrid.build(140, 180, [rotation_angle(r)])
        hit = np.unique(grid.to_canvas[0].numpy())
        assert set(hit) == set(range(140 * 180 + 1))


def test_round_trip_is_identity_for_right_angles():
    h, w = SMALL_HW
    x = _heightmap(h, w)[None]
    grid = RotationGrid.build(h, w, [rotation_angle(r) for r in range(0, 16, 4)])
    back = rotate_from_canvas(rotate_to_canvas(x, grid), grid)
    for k in range(4):
        torch.testing.assert_close(back[:, k], x, rtol=0, atol=0)


def test_round_trip_moves_pixels_by_at_most_one_for_other_angles():
    """Nearest-neighbour rotation is not invertible: forward and back lands within one pixel per axis."""
    h, w = 140, 180
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    for r in range(16):
        theta = rotation_angle(r)
        n = canvas_size(h, w)
        fwd = _sample_index((n, n), (h, w), theta)
        bwd = _sample_index((h, w), (n, n), -theta)
        src = fwd[bwd].reshape(h, w)  # heightmap pixel whose value lands on each pixel after the round trip
        assert (bwd < n * n).all()  # every back-rotation sample lies on the canvas
        src = src[1:-1, 1:-1].ravel()  # the interior: on the border a round trip may read the zero padding
        assert (src < h * w).all()
        dr, dc = src // w - rows[1:-1, 1:-1].ravel(), src % w - cols[1:-1, 1:-1].ravel()
        assert np.abs(dr).max() <= 1 and np.abs(dc).max() <= 1
        exact = np.mean((dr == 0) & (dc == 0))
        assert exact == 1.0 if r % 4 == 0 else exact > 0.6, (r, exact)


def test_hot_pixel_rotated_by_90_degrees_lands_where_expected():
    """J(u') = I(R(theta) u'): a pixel at u = (col, row) from the centre appears at u' = R(-theta) u."""
    h, w = SMALL_HW
    x = torch.zeros(1, 1, h, w)
    i, j = 10, 30  # row, col: (u_col, u_row) = (30 - 21.5, 10 - 17.5) = (8.5, -7.5)
    x[0, 0, i, j] = 1.0
    grid = RotationGrid.build(h, w, [math.pi / 2])
    canvas = rotate_to_canvas(x, grid)[0, 0, 0]
    n, c = grid.size, (grid.size - 1) / 2
    u_col, u_row = j - (w - 1) / 2, i - (h - 1) / 2
    # R(-90 deg) (x, y) = (y, -x)
    exp_col, exp_row = c + u_row, c - u_col
    hot = torch.nonzero(canvas)
    assert hot.tolist() == [[int(exp_row), int(exp_col)]]
    assert canvas.sum() == 1.0 and n == 56
    # in base-frame terms: the pixel lies +x (right) of the centre; in the canvas of rotation 90 deg it lies
    # "up" (towards -row), i.e. the scene turned by -90 deg so that the +y axis now runs along +col
    back = rotate_from_canvas(rotate_to_canvas(x, grid), grid)
    assert back[0, 0, 0, i, j] == 1.0 and back.sum() == 1.0


def test_finger_axis_of_each_rotation_is_horizontal_on_the_canvas():
    """A line through the centre along (cos theta_r, sin theta_r) (x = col, y = row) runs along +col on canvas r."""
    h, w = 140, 180
    ci, cj = (h - 1) / 2, (w - 1) / 2
    for r in (0, 2, 4, 6, 7):
        theta = rotation_angle(r)
        x = torch.zeros(1, 1, h, w)
        for t in np.arange(3, 60, 0.25):  # one half-line: from near the centre outwards along +theta
            x[0, 0, round(ci + t * math.sin(theta)), round(cj + t * math.cos(theta))] = 1.0
        grid = RotationGrid.build(h, w, [theta])
        canvas = rotate_to_canvas(x, grid)[0, 0, 0]
        rows, cols = torch.nonzero(canvas, as_tuple=True)
        c = (grid.size - 1) / 2
        assert (rows.float() - c).abs().max() <= 1.5, r  # on the horizontal through the centre
        assert (cols.float() - c).min() > 0, r           # on the +col side


# ---------------------------------------------------------------- architecture


def _convs(module: nn.Module) -> list[tuple[int, int, int]]:
    return [(m.in_channels, m.out_channels, m.kernel_size[0]) for m in module.modules() if isinstance(m, nn.Conv2d)]


def test_architecture_matches_the_listing_at_full_width():
    """Sec. VI at width 1.0, constructed on the meta device (no weights allocated, nothing run for real)."""
    m = build_model(device="meta", width=1.0)
    p = m.perception
    # Perception: C(3,64)-MP-RB(128)-MP-RB(256)-RB(512)
    kinds = [type(layer).__name__ for layer in p]
    assert kinds == ["Conv2d", "BatchNorm2d", "ReLU", "MaxPool", "ResidualBlock", "MaxPool",
                     "ResidualBlock", "ResidualBlock"]
    assert _convs(p[0]) == [(4, 64, 3)]
    assert [b.conv2.out_channels for b in p if isinstance(b, ResidualBlock)] == [128, 256, 512]
    assert _convs(p[4]) == [(64, 128, 3), (128, 128, 3), (64, 128, 1)]  # two 3x3 convs + 1x1 projection
    assert _convs(p[6]) == [(128, 256, 3), (256, 256, 3), (128, 256, 1)]
    assert _convs(p[7]) == [(256, 512, 3), (512, 512, 3), (256, 512, 1)]
    # Grasping RB(256)-RB(128)-UP-RB(64)-UP-C(1,2); throwing the same with C(1,1); input mu (512) + k (128)
    for head, c_out in ((m.grasp_head, 2), (m.throw_head, 1)):
        kinds = [type(layer).__name__ for layer in head]
        assert kinds == ["ResidualBlock", "ResidualBlock", "Upsample", "ResidualBlock", "Upsample", "Conv2d"]
        assert _convs(head) == [(640, 256, 3), (256, 256, 3), (640, 256, 1),
                                (256, 128, 3), (128, 128, 3), (256, 128, 1),
                                (128, 64, 3), (64, 64, 3), (128, 64, 1),
                                (64, c_out, 1)]
    assert m.condition_channels == 128
    # 7 layers per module as the paper counts them: 1 + 2 x 3 convs in the perception trunk,
    # 2 x 3 + 1 in each head (projections aside)
    n_bn = sum(isinstance(x, nn.BatchNorm2d) for x in m.modules())
    assert n_bn == 1 + 3 * 3 + 2 * 3 * 3
    n = parameter_count(m)
    assert n == 10_474_563 and abs(n - 10.5e6) < 0.05e6


def test_feature_and_output_sizes_at_full_width():
    """mu is 35 x 45 x 512 for a 140 x 180 heightmap; output maps are full resolution (meta device)."""
    m = build_model(device="meta", width=1.0).eval()
    x = torch.empty(1, 4, 140, 180, device="meta")
    assert tuple(m.perception(x).shape) == (1, 512, 35, 45)
    out = m.features(x, torch.empty(1, device="meta"))
    assert tuple(out.grasp_logits.shape) == (1, 2, 140, 180) and tuple(out.throw.shape) == (1, 140, 180)
    g, t = m(torch.empty(4, 140, 180, device="meta"), 2.5)
    assert tuple(g.shape) == (8, 140, 180) and tuple(t.shape) == (8, 140, 180)  # new models: 8 over 180 deg


def test_width_multiplier_and_defaults():
    half = build_model(device="meta", width=0.5)
    assert _convs(half.perception)[0] == (4, 32, 3)
    assert half.condition_channels == 64
    assert parameter_count(half) == 2_621_987
    assert default_width("cuda") == 1.0 and default_width("cpu") == CPU_DEFAULT_WIDTH
    assert build_model(device="meta").config.width == CPU_DEFAULT_WIDTH
    with pytest.raises(ValueError):
        ModelConfig(width=0.0)


def test_pool_and_upsample_alignment(tiny_model):
    """Two MPs and two UPs map output pixel m to input coordinate m + 0.5 (not PyTorch's default m - 1.5).

    Max pooling of an increasing ramp returns a window's right end, of a decreasing ramp (minus) its left end;
    their mean is the window centre, and bilinear upsampling of a linear ramp is exact in the interior.
    """
    pools = [layer for layer in tiny_model.perception if isinstance(layer, MaxPool)]
    ups = [layer for layer in tiny_model.grasp_head if isinstance(layer, Upsample)]
    assert len(pools) == 2 and len(ups) == 2
    ramp = torch.arange(64, dtype=torch.float64).expand(1, 1, 8, 64)

    def chain(x: torch.Tensor) -> torch.Tensor:
        for layer in (*pools, *ups):
            x = layer(x)
        return x

    centre = (chain(ramp) - chain(-ramp)) / 2
    m = torch.arange(64, dtype=torch.float64)
    torch.testing.assert_close(centre[0, 0, 4, 8:56], m[8:56] + 0.5)


# ---------------------------------------------------------------- forward


def test_output_shapes_and_ranges(tiny_model):
    tiny_model.eval()
    with torch.inference_mode():
        g, t = tiny_model(_heightmap(140, 180), 3.0)
        assert g.shape == (16, 140, 180) and t.shape == (16, 140, 180)
        assert g.min() >= 0 and g.max() <= 1 and torch.isfinite(t).all()
        gb, tb = tiny_model(_heightmap(*SMALL_HW, batch=2), torch.tensor([2.0, 3.0]), rotations=[3, 5])
        assert gb.shape == (2, 2, *SMALL_HW) and tb.shape == (2, 2, *SMALL_HW)
        m = tiny_model.forward_rotation(_heightmap(*SMALL_HW), 3.0, 7)
        assert m.grasp_logits.shape == (2, *SMALL_HW) and m.throw.shape == SMALL_HW
    assert tiny_model.angles(4) == [0.0, math.pi / 8, math.pi / 4, 3 * math.pi / 8]
    with pytest.raises(ValueError):
        tiny_model(_heightmap(*SMALL_HW), 1.0, rotations=17)
    with pytest.raises(ValueError):
        tiny_model(_heightmap(*SMALL_HW), 1.0, rotations=[16])


def _settle_batch_norm(model: TossingNet) -> None:
    """A few training-mode passes so the running statistics are not the trivial initial ones."""
    model.train()
    with torch.no_grad():
        for s in range(3):
            model(_heightmap(*SMALL_HW, seed=10 + s), 2.0 + s, rotations=4)
    model.eval()


def test_batched_equals_per_rotation(tiny_model):
    _settle_batch_norm(tiny_model)
    x = _heightmap(*SMALL_HW, seed=1)
    with torch.inference_mode():
        g, t = tiny_model(x, 2.7)
        for r in range(16):
            m = tiny_model.forward_rotation(x, 2.7, r)
            torch.testing.assert_close(m.grasp_prob, g[r], rtol=0, atol=1e-5)
            torch.testing.assert_close(m.throw, t[r], rtol=0, atol=1e-5)
        # a batch of heightmaps with one condition each equals the heightmaps one at a time
        xb = _heightmap(*SMALL_HW, seed=2, batch=2)
        gb, tb = tiny_model(xb, torch.tensor([1.5, 3.5]), rotations=[0, 9])
        for b, v in enumerate((1.5, 3.5)):
            g1, t1 = tiny_model(xb[b], v, rotations=[0, 9])
            torch.testing.assert_close(gb[b], g1, rtol=0, atol=1e-5)
            torch.testing.assert_close(tb[b], t1, rtol=0, atol=1e-5)


def test_gradient_flows_only_through_the_executed_pixel():
    torch.manual_seed(0)
    model = build_model(width=TINY, seed=1).train()
    x = _heightmap(*SMALL_HW, seed=3)
    i, j, r = 20, 11, 5

    def grads(mask_pixel: tuple[int, int] | None) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
        model.zero_grad(set_to_none=True)
        torch.manual_seed(0)
        m = model.forward_rotation(x, 3.0, r)
        m.grasp_logits.retain_grad()
        m.throw.retain_grad()
        if mask_pixel is None:  # the loss at (i, j) only, as the trainer takes it
            loss = F.cross_entropy(m.grasp_logits[:, i, j][None], torch.tensor([1])) \
                + F.smooth_l1_loss(m.throw[i, j], torch.tensor(0.3))
        else:  # a dense per-pixel loss with every other pixel masked to zero (the paper's "0 loss")
            mask = torch.zeros(SMALL_HW)
            mask[mask_pixel] = 1.0
            ce = F.cross_entropy(m.grasp_logits[None], torch.ones(1, *SMALL_HW, dtype=torch.long), reduction="none")
            hub = F.smooth_l1_loss(m.throw, torch.full(SMALL_HW, 0.3), reduction="none")
            loss = ((ce[0] + hub) * mask).sum()
        loss.backward()
        return [p.grad.clone() for p in model.parameters()], m.grasp_logits.grad, m.throw.grad

    g_px, dlogits, dthrow = grads(None)
    # the output gradient is zero everywhere but the executed pixel
    nz = torch.nonzero(dlogits.abs().sum(0)).tolist()
    assert nz == [[i, j]] and torch.nonzero(dthrow).tolist() == [[i, j]]
    # parameters receive gradient (both heads and the trunk)
    named = dict(zip([n for n, _ in model.named_parameters()], g_px, strict=True))
    for name in ("perception.0.weight", "grasp_head.5.weight", "throw_head.5.weight", "grasp_head.0.conv1.weight"):
        assert named[name].abs().sum() > 0, name
    # equal to the dense loss masked to that pixel; other pixels' losses contribute nothing
    g_mask, _, _ = grads((i, j))
    for a, b in zip(g_px, g_mask, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)
    g_other, _, _ = grads((i + 3, j - 4))
    assert any(not torch.allclose(a, b) for a, b in zip(g_px, g_other, strict=True))


def test_xavier_initialisation():
    model = build_model(width=0.5, seed=0)
    convs = [m for m in model.modules() if isinstance(m, nn.Conv2d)]
    for c in convs:
        fan_in = c.in_channels * c.kernel_size[0] * c.kernel_size[1]
        fan_out = c.out_channels * c.kernel_size[0] * c.kernel_size[1]
        bound = math.sqrt(6.0 / (fan_in + fan_out))
        w = c.weight.detach()
        assert w.abs().max() <= bound + 1e-7
        if w.numel() >= 10_000:  # uniform(-b, b) has std b / sqrt(3)
            assert abs(w.std().item() - bound / math.sqrt(3)) < 0.05 * bound
        if c.bias is not None:
            assert (c.bias == 0).all()
    for bn in (m for m in model.modules() if isinstance(m, nn.BatchNorm2d)):
        assert (bn.weight == 1).all() and (bn.bias == 0).all()
    # seeded construction is reproducible
    other = build_model(width=0.5, seed=0)
    assert all(torch.equal(a, b) for a, b in zip(model.parameters(), other.parameters(), strict=True))


def test_fresh_throw_output_is_zero_yet_trainable():
    """The default zero last throwing layer: delta = 0 everywhere at first, and one SGD step moves it."""
    model = build_model(width=TINY, seed=0).train()
    x = _heightmap(*SMALL_HW, seed=2)
    m = model.forward_rotation(x, 2.0, 3)
    assert torch.count_nonzero(m.throw) == 0
    F.smooth_l1_loss(m.throw[5, 7], torch.tensor(0.5)).backward()
    assert model.throw_head[-1].weight.grad.abs().sum() > 0
    torch.optim.SGD(model.parameters(), lr=0.1).step()
    assert model.forward_rotation(x, 2.0, 3).throw.abs().max() > 0
    with pytest.raises(ValueError, match="throw_output_init"):
        build_model(width=TINY, throw_output_init="ones")


def test_conditioning_image_changes_both_outputs():
    model = build_model(width=TINY, seed=0, throw_output_init="xavier")
    _settle_batch_norm(model)
    x = _heightmap(*SMALL_HW, seed=4)
    with torch.inference_mode():
        g1, t1 = model(x, 1.0, rotations=2)
        g2, t2 = model(x, 4.0, rotations=2)
    assert (g1 - g2).abs().max() > 1e-4 and (t1 - t2).abs().max() > 1e-4


def test_a_scaled_condition_is_the_raw_one_mapped_by_its_offset_and_scale():
    """A model with condition_offset o and scale s at condition c computes what the same weights at offset 0 and
    scale 1 compute at (c - o) / s; old checkpoints (no such fields) rebuild at 0 and 1."""
    from dataclasses import asdict

    from tossingbot.learning.pretrained import model_config_of

    raw = build_model(width=TINY, seed=0, throw_output_init="xavier", condition="after-norm")
    scaled = build_model(width=TINY, seed=0, throw_output_init="xavier", condition="after-norm",
                         condition_offset=1.4, condition_scale=0.25)
    scaled.load_state_dict(raw.state_dict())
    x = _heightmap(*SMALL_HW, seed=4)
    with torch.inference_mode():
        a, b = raw.eval()(x, (1.9 - 1.4) / 0.25, rotations=2), scaled.eval()(x, 1.9, rotations=2)
    assert torch.allclose(a[0], b[0], atol=1e-6) and torch.allclose(a[1], b[1], atol=1e-6)
    old = {k: v for k, v in asdict(ModelConfig(width=TINY)).items() if not k.startswith("condition_")}
    cfg = model_config_of({"model_config": old})
    assert (cfg.condition_offset, cfg.condition_scale) == (0.0, 1.0)
    for bad in ({"condition_scale": 0.0}, {"condition_scale": -1.0}, {"condition_offset": float("nan")},
                {"condition_scale": True}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            ModelConfig(width=TINY, **bad)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_forward_on_cuda_matches_cpu():
    cpu = build_model(device="cpu", width=TINY, seed=0).eval()
    gpu = build_model(device="cuda", width=TINY, seed=0).eval()
    assert gpu.config.width == TINY and default_width("cuda") == 1.0
    x = _heightmap(140, 180, seed=5)
    with torch.inference_mode():
        g_c, t_c = cpu(x, 3.0)
        g_g, t_g = gpu(x.cuda(), 3.0)
    assert g_g.device.type == "cuda"
    torch.testing.assert_close(g_g.cpu(), g_c, rtol=0, atol=1e-3)
    torch.testing.assert_close(t_g.cpu(), t_c, rtol=0, atol=1e-3)


def test_bench_inference_smoke(capsys):
    from tossingbot.bench.inference import bench_inference, print_report

    report = bench_inference(widths=(0.0625,), devices=("cpu",), repeats=1, warmup=0, min_repeats=1, rotations=2,
                             threads=(1,), precisions=("fp32",))
    (r,) = report["results"]
    assert r["width"] == 0.0625 and r["threads"] == 1 and r["parameters"] == parameter_count(
        build_model(device="meta", width=0.0625))
    assert r["batched"]["median_s"] > 0 and r["loop"]["repeats"] == 1 and r["gflop"] > 0
    assert report["torch"] == torch.__version__ and report["paper_s"] == 0.220
    print_report(report)
    assert "batched" in capsys.readouterr().out


# ---------------------------------------------------------------- symmetry, padding, two conditionings


def test_new_models_hold_each_grasp_once_and_the_paper_layout_twice():
    """8 rotations over 180 deg are the 16 over 360 deg modulo 180 deg: the same grasps, each once."""
    new, paper = ModelConfig(), ModelConfig(**PAPER_ROTATIONS)
    assert (new.num_rotations, new.rotation_span) == (8, math.pi)
    half = [new.angle(r) for r in range(8)]
    full = [paper.angle(r) for r in range(16)]
    assert half == pytest.approx(full[:8], abs=0) and half == pytest.approx([math.radians(22.5 * r) for r in range(8)])
    for r in range(16):  # the two halves of the paper's set are the same finger axes
        assert full[r] - half[r % 8] == pytest.approx(math.pi * (r // 8), abs=1e-12)
    assert [paper.partner(r) for r in range(16)] == [(r + 8) % 16 for r in range(16)]
    assert all(new.partner(r) is None for r in range(8))
    assert rotation_angle(3, 8, math.pi) == pytest.approx(3 * math.pi / 8) and rotation_angle(3) == 3 * math.pi / 8
    for bad in ({"rotation_span": 0.0}, {"rotation_span": 7.0}, {"num_rotations": 0}, {"pad_values": (0.0, 1.0)}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            ModelConfig(**bad)


def test_checkpoints_saved_without_the_new_fields_rebuild_as_they_were_trained():
    from dataclasses import asdict

    from tossingbot.learning.pretrained import model_config_of

    old = {k: v for k, v in asdict(ModelConfig(width=TINY, **PAPER_ROTATIONS)).items()
           if k not in ("rotation_span", "pad_values")}
    cfg = model_config_of({"model_config": old})
    assert (cfg.num_rotations, cfg.rotation_span, cfg.pad_values) == (16, 2 * math.pi, None)
    cfg = model_config_of({"width": 0.25})  # only a width recorded: the paper's rotations too
    assert (cfg.num_rotations, cfg.rotation_span, cfg.pad_values) == (16, 2 * math.pi, None)
    new = asdict(ModelConfig(width=TINY, pad_values=(1.0, 2.0, 3.0, 4.0)))
    assert model_config_of({"model_config": new}) == ModelConfig(width=TINY, pad_values=(1.0, 2.0, 3.0, 4.0))


def test_an_eight_rotation_model_runs_the_angles_of_its_config():
    model = build_model(width=TINY, seed=0).eval()
    assert model.angles() == pytest.approx([r * math.pi / 8 for r in range(8)])
    x = _heightmap(*SMALL_HW, seed=6)
    with torch.inference_mode():
        g, t = model(x, 2.0)
        assert g.shape == t.shape == (8, *SMALL_HW)
        # rotation r of 8 over 180 deg is rotation r of the paper's 16 over 360 deg: same canvas, same output
        paper = build_model(width=TINY, seed=0, **PAPER_ROTATIONS).eval()
        g16, t16 = paper(x, 2.0, rotations=8)
    torch.testing.assert_close(g, g16, rtol=0, atol=0)
    torch.testing.assert_close(t, t16, rtol=0, atol=0)
    with pytest.raises(ValueError):
        model(x, 1.0, rotations=[8])


def test_the_canvas_outside_the_heightmap_reads_the_pad_values():
    h, w = SMALL_HW
    x = torch.zeros(1, 4, h, w)
    grid = RotationGrid.build(h, w, [0.0, math.pi / 8])
    zero = rotate_to_canvas(x, grid)
    pad = torch.tensor([-1.0, -2.0, -3.0, -4.0])
    floor = rotate_to_canvas(x, grid, pad)
    outside = grid.to_canvas == h * w  # (R, N*N): canvas pixels off the heightmap
    assert outside.any() and (zero == 0).all()
    flat = floor.reshape(1, 2, 4, -1)
    for c in range(4):
        assert (flat[0, :, c][outside] == pad[c]).all() and (flat[0, :, c][~outside] == 0).all()
    # a model pads with its config's values (normalised empty floor); None keeps the zero padding
    stats = type("Stats", (), {"color_mean": (0.5, 0.4, 0.3), "color_std": (0.25, 0.2, 0.1), "height_mean": 0.02,
                               "height_std": 0.01})()
    from tossingbot.learning.model import floor_pad_values

    values = floor_pad_values(stats)
    assert values == pytest.approx((-2.0, -2.0, -3.0, -2.0))
    padded = build_model(width=TINY, seed=0, pad_values=values).eval()
    plain = build_model(width=TINY, seed=0).eval()
    assert "pad" not in padded.state_dict()  # from the config: old state dicts load into either
    plain.load_state_dict(padded.state_dict(), strict=True)
    xs = _heightmap(*SMALL_HW, seed=7)
    with torch.inference_mode():
        assert not torch.allclose(padded(xs, 2.0)[0], plain(xs, 2.0)[0])


def test_each_head_takes_its_own_condition_in_one_pass():
    """throw_condition conditions the throwing head only: the grasp maps are those at ``condition``, the throw maps
    those at ``throw_condition``, from one perception pass."""
    model = build_model(width=TINY, seed=0, throw_output_init="xavier")
    _settle_batch_norm(model)
    x = _heightmap(*SMALL_HW, seed=8)
    with torch.inference_mode():
        both = model.forward_maps(x, 1.5, [2], throw_condition=3.0)
        at_g = model.forward_maps(x, 1.5, [2])
        at_t = model.forward_maps(x, 3.0, [2])
        one = model.forward_rotation(x, 1.5, 2, throw_condition=3.0)
    torch.testing.assert_close(both.grasp_logits, at_g.grasp_logits, rtol=0, atol=1e-6)
    torch.testing.assert_close(both.throw, at_t.throw, rtol=0, atol=1e-6)
    assert (both.throw - at_g.throw).abs().max() > 1e-4
    torch.testing.assert_close(one.throw, both.throw[0], rtol=0, atol=1e-6)
