"""The network f(I, p) of Sec. VI: perception, grasping and throwing modules, all rotations in one batch.

Layers (Sec. VI, "Network architecture details"), at width 1.0:

- Perception: C(3,64)-MP-RB(128)-MP-RB(256)-RB(512)  -> mu, 512 channels at 1/4 resolution
  (35 x 45 for a 140 x 180 heightmap, the paper's "45 x 35 x 512").
- mu is concatenated with a k = 128 channel image whose every pixel holds the conditioning scalar
  (``ModelConfig.condition`` "concat", the default); "after-norm" keeps the heads' first block's response to
  that image out of its batch norm (``tossingbot.learning.layers.ConditionedResidualBlock``).
- Grasping: RB(256)-RB(128)-UP-RB(64)-UP-C(1,2) -> logits (fail, success); grasp_prob = softmax[success].
- Throwing: RB(256)-RB(128)-UP-RB(64)-UP-C(1,1) -> the throw output.

C(k,c): k x k convolution with c output channels ("same" padding); C(3,64) is followed by batch norm
and ReLU (a ResNet stem), the 1 x 1 output convolutions are plain (with bias). RB(c): ResNet basic
block, conv3x3-BN-ReLU-conv3x3-BN plus shortcut, then ReLU; the shortcut is a 1 x 1 projection with
batch norm where the channel count changes, else the identity. MP: 3 x 3 max pooling, stride 2.
UP: bilinear 2x upsampling (``align_corners=False``). Weights: Xavier (Glorot) uniform, zero biases,
batch norm scale 1 / shift 0 -- except the throwing head's last C(1,1), zero by default
(``ModelConfig.throw_output_init``), so a fresh Residual-physics model throws exactly as Physics-only.

Input: the normalised RGB-D heightmap, ``(4, H, W)`` float (RGB + height; rows along +y, columns
along +x of the robot base frame; 140 x 180 at 5 mm). The first convolution therefore has 4 input
channels (the "3" of C(3,64) is the kernel size).

Conditioning scalar (the value of every pixel of the k-channel image), passed by the caller in SI units:
- Residual-physics / Physics-only: v-hat, the physics controller's release speed ``||v_xy||`` (m/s);
  the throw output is then the residual delta (m/s).
- Regression / Regression-PoP: d = ``||r_xy - p_xy||``, the horizontal distance from release position
  to target (m); the throw output is then ``||v_xy||`` itself (m/s).

Rotations (see ``tossingbot.learning.rotations`` for the exact sign convention): rotation ``r`` of
``num_rotations`` spread over ``rotation_span`` is the angle ``theta_r = r * span / num_rotations``,
measured from +x towards +y in the base frame: the paper's 16 over 360 deg (multiples of 22.5 deg; the
shipped weights, and every checkpoint saved without ``rotation_span``), or, for new models, 8 over 180 deg
(the same 22.5 deg multiples modulo 180 deg). The canonical gripper of the network is "horizontal" on its
(rotated) input: the fingers close along the canvas's column axis. Output pixel ``(i, j)`` of rotation ``r``
is therefore the grasp centred on heightmap pixel ``(i, j)`` with the fingers closing along
``(cos theta_r, sin theta_r)`` in the x-y plane of the base frame.

Symmetry: theta and theta + 180 deg are the same grasp. ``planning.grasp.plan_grasp`` plans both and executes
the one whose pre-grasp IK solution is nearer the IK seed (the cell's fixed ``grasp_seed``); for theta_r and
theta_{r+8} it compares the same two poses, so it executes the same joints: the wrist, the grasp, the lifted
state the throw starts from and therefore the throw are identical for r and r + 8 of 16 (checked to 1e-9 rad
by ``tests/test_grasp_symmetry.py``). 16 rotations over 360 deg thus hold every grasp twice, learned apart
(each copy from half the data, and the argmax over 16 maps compares copies trained on different samples); 8
over 180 deg hold each once: the same action set, every sample trains the one map of its grasp, and inference
costs half. A 16-over-360 model can instead train r and r + 8 together and read their mean
(``tossingbot.learning.learner.TrainerConfig.pair_rotations``).

The heightmap is rotated with nearest-neighbour sampling onto a padded square canvas (228 x 228 for
140 x 180) so that no rotation crops it; the output maps are rotated back and cropped to H x W. The canvas
outside the heightmap is empty floor: ``ModelConfig.pad_values`` holds per input channel the normalised value
of colour 0 and height 0 ((0 - mean) / std), so the network sees floor there, as beyond the bin; None (models
saved before 2026-12-18, the shipped weights) pads with 0 after normalisation, which reads as mean colour at
mean height.

Alignment: the stride-2 pools and 2x upsamplings shift the output grid against the input grid. With
PyTorch's usual symmetric pool padding the network's output pixel m would read input m - 1.5 px; the
second pool here pads only bottom/right (window 2k..2k+2), which leaves +0.5 px, the least any pair of
odd-kernel stride-2 pools and bilinear 2x upsamplings allows (a constant half pixel, 2.5 mm, in the
rotated frame, which the fully convolutional layers absorb).

Width multiplier: every hidden channel count (64 ... 512, and k) is multiplied by ``width`` (rounded,
at least 1). 1.0 is the paper (10.47 M parameters), the default on CUDA. On CPU the default is 0.25
(16 ... 128 channels, k = 32; 0.66 M parameters): one 16-rotation pass costs 1237 GFLOP at full width
(on the 228 x 228 canvas), 310 at 0.5 and 78 at 0.25 (FLOPs scale with width^2). On the 2-core Xeon
this project is developed on, fp32, one torch thread, that is about 17 s, 6-7.5 s and 1.5-2 s per
16-rotation pass (machine shared with other jobs): only 0.25 keeps an inference + training step
(16-rotation inference plus one rotation forward/backward) near the simulator's pace. ``tossingbot
bench inference`` measures all widths (and bfloat16 autocast, which on AMX CPUs runs width 0.5 about
as fast as fp32 runs 0.25).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from tossingbot.learning.layers import ConditionedResidualBlock, MaxPool, ResidualBlock, Upsample
from tossingbot.learning.rotations import (
    FULL_TURN,
    HALF_TURN,
    RotationGrid,
    rotate_from_canvas,
    rotate_to_canvas,
    rotation_angle,
    symmetric_partner,
)

PAPER_WIDTH = 1.0
CPU_DEFAULT_WIDTH = 0.25
#: Window placement of the two MP layers (centred on even pixels or not); see "Alignment" in the module docstring.
POOL_CENTRED: tuple[bool, bool] = (True, False)


def default_width(device: torch.device | str | None = None) -> float:
    """Default width multiplier for ``device``: 1.0 (the paper) on CUDA, ``CPU_DEFAULT_WIDTH`` elsewhere."""
    dev = torch.device(device) if device is not None else torch.device("cpu")
    return PAPER_WIDTH if dev.type == "cuda" else CPU_DEFAULT_WIDTH


#: ``RunSettings.grasp_symmetry``: "half-turn" (8 rotations over pi), "pair" or "none" (16 over 2 pi; "pair"
#: trains and reads r and r + 8 as one grasp, ``TrainerConfig.pair_rotations``).
GRASP_SYMMETRIES = ("half-turn", "pair", "none")
#: ``RunSettings.canvas_padding``: "floor" (``floor_pad_values``) or "zero" (0 after normalisation).
CANVAS_PADDINGS = ("floor", "zero")


def rotation_config(symmetry: str) -> dict:
    """``num_rotations`` and ``rotation_span`` (rad) of a fresh model for a ``GRASP_SYMMETRIES`` choice."""
    if symmetry not in GRASP_SYMMETRIES:
        raise ValueError(f"grasp symmetry must be one of {GRASP_SYMMETRIES}, got {symmetry!r}")
    return {"num_rotations": 8, "rotation_span": HALF_TURN} if symmetry == "half-turn" else {
        "num_rotations": 16, "rotation_span": FULL_TURN}


def floor_pad_values(stats) -> tuple[float, ...]:
    """Per input channel (R, G, B, height) the normalised value of empty floor, colour 0 and height 0:
    ``(0 - mean) / std`` of ``stats`` (a ``tossingbot.perception.heightmap.HeightmapStats``)."""
    from tossingbot.perception.heightmap import normalise

    x = normalise(np.zeros((1, 1, 3), np.uint8), np.zeros((1, 1), np.float32), stats)
    return tuple(float(v) for v in x[:, 0, 0])


#: ``ModelConfig`` fields added since checkpoints were first saved, with the value a checkpoint saved without
#: them was trained with (not today's default): ``tossingbot.learning.pretrained.model_config_of`` fills them in.
MODEL_CONFIG_ADDED: dict[str, object] = {
    "num_rotations": 16,  # a checkpoint recording only its width: the paper's 16 rotations ...
    "rotation_span": FULL_TURN,  # added 2026-12-18: ... over 360 deg
    "pad_values": None,  # added 2026-12-18: the canvas padded with 0 after normalisation
    "condition": "concat",  # added 2026-12-20: the conditioning image concatenated to mu, through batch norm
    "condition_offset": 0.0,  # added 2026-12-25 (with condition_scale): the conditioning image held the scalar itself
    "condition_scale": 1.0,
}

#: ``ModelConfig.condition``: how the heads see the conditioning image (see ``Head``).
CONDITIONS = ("concat", "after-norm")


@dataclass(frozen=True)
class ModelConfig:
    """Hyper-parameters of the network. ``width`` scales every hidden channel count (1.0 = Sec. VI).

    ``num_rotations`` over ``rotation_span`` (rad): the grasp angles (see "Rotations" and "Symmetry" in the
    module docstring); 8 over pi by default, the paper's 16 over 2 pi for the shipped weights. ``pad_values``:
    per input channel, the canvas value outside the heightmap (the normalised empty floor), or None for 0.
    ``condition_offset`` and ``condition_scale``: the heads' conditioning image holds (c - offset) / scale, c the
    method's scalar (v_hat in m/s, or d in m for Regression); 0 and 1 give c itself, as Sec. VI draws it (and every
    model before 2026-12-25). A run's fresh model may centre it on its cell's boxes (``--condition-scaling cell``),
    so that the image spans -1..1 over the targets instead of being nearly a constant."""

    width: float = PAPER_WIDTH
    in_channels: int = 4            # RGB + height
    condition_channels: int = 128   # k, before the width multiplier
    num_rotations: int = 8          # grasp angles, equally spaced over rotation_span: 8 x 22.5 deg
    rotation_span: float = HALF_TURN  # rad: pi (each grasp of the symmetric gripper once) or 2 pi (the paper's)
    perception: tuple[int, ...] = (64, 128, 256, 512)   # C(3,64), RB(128), RB(256), RB(512)
    head: tuple[int, ...] = (256, 128, 64)              # RB(256), RB(128), RB(64)
    grasp_outputs: int = 2          # C(1,2): fail / success logits
    throw_outputs: int = 1          # C(1,1)
    throw_output_init: str = "zeros"  # the throwing head's last C(1,1): "zeros" (delta = 0 at first) or "xavier"
    pad_values: tuple[float, ...] | None = None  # per input channel, the canvas outside the heightmap; None: 0
    condition: str = "concat"  # the heads' conditioning image: "concat" (through batch norm) or "after-norm"
    condition_offset: float = 0.0  # the heads see (c - condition_offset) / condition_scale (c's unit: m/s, or m)
    condition_scale: float = 1.0   # > 0; with offset 0 the heads see c itself, as Sec. VI draws it

    def channels(self, c: int) -> int:
        """A hidden channel count ``c`` of the paper at this width."""
        return max(1, round(c * self.width))

    def __post_init__(self) -> None:
        if not self.width > 0:
            raise ValueError(f"width must be > 0, got {self.width}")
        if self.condition not in CONDITIONS:
            raise ValueError(f"condition must be one of {CONDITIONS}, got {self.condition!r}")
        for k in ("condition_offset", "condition_scale"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{k} must be a finite number, got {v!r}")
            object.__setattr__(self, k, float(v))
        if not self.condition_scale > 0:
            raise ValueError(f"condition_scale must be > 0, got {self.condition_scale!r}")
        if self.throw_output_init not in ("zeros", "xavier"):
            raise ValueError(f"throw_output_init must be 'zeros' or 'xavier', got {self.throw_output_init!r}")
        if isinstance(self.num_rotations, bool) or not isinstance(self.num_rotations, int) or self.num_rotations < 1:
            raise ValueError(f"num_rotations must be an integer >= 1, got {self.num_rotations!r}")
        span = self.rotation_span
        if isinstance(span, bool) or not isinstance(span, (int, float)) or not 0 < span <= FULL_TURN + 1e-9:
            raise ValueError(f"rotation_span must be in (0, 2 pi] rad, got {span!r}")
        if self.pad_values is not None:
            pad = tuple(self.pad_values)
            if len(pad) != self.in_channels or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in pad):
                raise ValueError(f"pad_values must be {self.in_channels} finite numbers (one per input channel) or "
                                 f"None, got {self.pad_values!r}")
            object.__setattr__(self, "pad_values", tuple(float(v) for v in pad))

    def angle(self, r: int) -> float:
        """The gripper angle (rad, +x towards +y) of rotation ``r``."""
        return rotation_angle(r, self.num_rotations, self.rotation_span)

    def partner(self, r: int) -> int | None:
        """The rotation that is the same grasp as ``r`` (its angle + pi), or None (span pi: there is none)."""
        return symmetric_partner(r, self.num_rotations, self.rotation_span)


class Maps(NamedTuple):
    """Full-resolution outputs of one or more rotations, ``(..., H, W)`` in the heightmap frame."""

    grasp_logits: torch.Tensor  # (..., 2, H, W): [fail, success] logits
    throw: torch.Tensor         # (..., H, W): residual delta (m/s) or ||v_xy|| (m/s) for Regression

    @property
    def grasp_prob(self) -> torch.Tensor:
        """Predicted grasp success probability, ``(..., H, W)`` in [0, 1]."""
        return torch.softmax(self.grasp_logits.float(), dim=-3)[..., 1, :, :]  # fp32 also under bf16 autocast


class Perception(nn.Sequential):
    """C(3,64)-MP-RB(128)-MP-RB(256)-RB(512): ``(B, 4, H, W)`` -> mu ``(B, 512w, ceil(H/4), ceil(W/4))``."""

    def __init__(self, cfg: ModelConfig) -> None:
        c0, c1, c2, c3 = (cfg.channels(c) for c in cfg.perception)
        super().__init__(
            nn.Conv2d(cfg.in_channels, c0, 3, padding=1, bias=False), nn.BatchNorm2d(c0), nn.ReLU(inplace=True),
            MaxPool(POOL_CENTRED[0]),
            ResidualBlock(c0, c1),
            MaxPool(POOL_CENTRED[1]),
            ResidualBlock(c1, c2),
            ResidualBlock(c2, c3),
        )


class Head(nn.Sequential):
    """RB(256)-RB(128)-UP-RB(64)-UP-C(1,c_out): mu ``(B, 512w, h, w)`` and the conditioning image ``(B, kw, h, w)``
    -> ``(B, c_out, 4h, 4w)``. ``cfg.condition`` "concat": the first RB takes their concatenation; "after-norm":
    the first RB is a ``ConditionedResidualBlock`` (the image's response added after batch norm)."""

    def __init__(self, cfg: ModelConfig, c_mu: int, c_cond: int, c_out: int) -> None:
        h0, h1, h2 = (cfg.channels(c) for c in cfg.head)
        self.concat = cfg.condition == "concat"
        super().__init__(
            ResidualBlock(c_mu + c_cond, h0) if self.concat else ConditionedResidualBlock(c_mu, c_cond, h0),
            ResidualBlock(h0, h1),
            Upsample(),
            ResidualBlock(h1, h2),
            Upsample(),
            nn.Conv2d(h2, c_out, 1),
        )

    def forward(self, mu: torch.Tensor, c_img: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        first, *rest = self
        y = first(torch.cat([mu, c_img], dim=1)) if self.concat else first(mu, c_img)
        for layer in rest:
            y = layer(y)
        return y


@dataclass
class _GridCache:
    """Per-model cache of rotation index maps, keyed by (H, W, rotation indices, device)."""

    grids: dict[tuple, RotationGrid] = field(default_factory=dict)

    def get(self, h: int, w: int, indices: tuple[int, ...], cfg: ModelConfig, device: torch.device) -> RotationGrid:
        key = (h, w, indices, cfg.num_rotations, cfg.rotation_span, str(device))
        if key not in self.grids:
            angles = [cfg.angle(r) for r in indices]
            self.grids[key] = RotationGrid.build(h, w, angles, device)
        return self.grids[key]


class TossingNet(nn.Module):
    """f(I, p): grasp success probability and throw output per pixel and rotation.

    ``forward(heightmap, condition, rotations=None)`` runs the requested rotations (None: all) as one batch;
    ``forward_rotation(heightmap, condition, rotation_index)`` runs one (e.g. the executed one, with
    gradients, for training). Both use the module's current mode: call ``eval()`` for inference with
    batch-norm running statistics, and wrap inference in ``torch.inference_mode()``.

    ``throw_condition`` (``forward_maps``, ``forward_rotation``): the throwing head's scalar when it differs
    from the grasping head's (training: the grasp label belongs to the target's v_hat, the throw label to the
    landing's); the perception module runs once either way. None: both heads see ``condition``.
    """

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or ModelConfig()
        self.perception = Perception(cfg)
        c_mu, c_cond = cfg.channels(cfg.perception[-1]), cfg.channels(cfg.condition_channels)
        self.grasp_head = Head(cfg, c_mu, c_cond, cfg.grasp_outputs)
        self.throw_head = Head(cfg, c_mu, c_cond, cfg.throw_outputs)
        self._grids = _GridCache()
        pad = None if cfg.pad_values is None else torch.tensor(cfg.pad_values, dtype=torch.float32)
        self.register_buffer("pad", pad, persistent=False)  # from the config: not in the state dict
        xavier_init(self)
        if cfg.throw_output_init == "zeros":
            # Deviation from "Xavier everywhere": a zero last layer makes the fresh residual delta exactly 0,
            # so Residual-physics starts as Physics-only instead of at +-2 m/s of random residual (the
            # gradient still reaches the layer: its input activations are not zero).
            nn.init.zeros_(self.throw_head[-1].weight)
            nn.init.zeros_(self.throw_head[-1].bias)

    @property
    def condition_channels(self) -> int:
        """k at this width: channels of the conditioning image."""
        return self.config.channels(self.config.condition_channels)

    def angles(self, rotations: int | Sequence[int] | None = None) -> list[float]:
        """Gripper angles (rad, from +x towards +y) of the rotation indices ``rotations`` selects (None: all)."""
        return [self.config.angle(r) for r in self._indices(rotations)]

    def _indices(self, rotations: int | Sequence[int] | None) -> tuple[int, ...]:
        n = self.config.num_rotations
        if rotations is None:
            return tuple(range(n))
        try:
            count = operator.index(rotations)  # type: ignore[arg-type]
        except TypeError:
            count = None
        if count is not None:
            if not 1 <= count <= n:
                raise ValueError(f"rotations={rotations}: give a count in 1..{n} or a list of indices")
            return tuple(range(count))
        idx = tuple(operator.index(r) for r in rotations)
        if not idx or any(not 0 <= r < n for r in idx):
            raise ValueError(f"rotation indices must be in 0..{n - 1}, got {idx}")
        return idx

    def features(self, x: torch.Tensor, condition: torch.Tensor, throw_condition: torch.Tensor | None = None) -> Maps:
        """The network on un-rotated input: ``x (B, 4, h, w)``, ``condition (B,)`` -> ``Maps`` at (h, w);
        ``throw_condition (B,)``, if given, conditions the throwing head instead of ``condition``.

        ``h`` and ``w`` should be multiples of 4 for the output to have the input's size.
        """
        mu = self.perception(x)
        b, _, fh, fw = mu.shape

        off, scale = self.config.condition_offset, self.config.condition_scale

        def image(c: torch.Tensor) -> torch.Tensor:  # the k-channel image holding (c - off) / scale at every pixel
            return ((c - off) / scale).to(mu.dtype).view(b, 1, 1, 1).expand(b, self.condition_channels, fh, fw)

        cg = image(condition)
        ct = cg if throw_condition is None else image(throw_condition)
        return Maps(self.grasp_head(mu, cg), self.throw_head(mu, ct)[:, 0])

    def _conditions(self, condition: float | torch.Tensor, b: int, x: torch.Tensor) -> torch.Tensor:
        cond = torch.as_tensor(condition, dtype=x.dtype, device=x.device).reshape(-1)
        if cond.numel() == 1:
            cond = cond.expand(b)
        if cond.numel() != b:
            raise ValueError(f"condition must be a scalar or have one value per heightmap ({b}), got {cond.numel()}")
        return cond

    def _run(self, heightmap: torch.Tensor, condition: float | torch.Tensor, indices: tuple[int, ...],
             throw_condition: float | torch.Tensor | None = None) -> tuple[Maps, bool]:
        x = heightmap if heightmap.dim() == 4 else heightmap.unsqueeze(0)
        if x.dim() != 4 or x.shape[1] != self.config.in_channels:
            raise ValueError(f"heightmap must be ({self.config.in_channels}, H, W) or (B, "
                             f"{self.config.in_channels}, H, W), got {tuple(heightmap.shape)}")
        b, _, h, w = x.shape
        cond = self._conditions(condition, b, x)
        t_cond = None if throw_condition is None else self._conditions(throw_condition, b, x)
        grid = self._grids.get(h, w, indices, self.config, x.device)
        r, n = len(indices), grid.size
        xr = rotate_to_canvas(x, grid, self.pad).reshape(b * r, -1, n, n)
        out = self.features(xr, cond.repeat_interleave(r), None if t_cond is None else t_cond.repeat_interleave(r))
        logits = rotate_from_canvas(out.grasp_logits.reshape(b, r, -1, n, n), grid)
        throw = rotate_from_canvas(out.throw.reshape(b, r, 1, n, n), grid)[:, :, 0]
        return Maps(logits, throw), heightmap.dim() == 4

    def forward_maps(self, heightmap: torch.Tensor, condition: float | torch.Tensor,
                     rotations: int | Sequence[int] | None = None,
                     throw_condition: float | torch.Tensor | None = None) -> Maps:
        """Like ``forward`` but returns logits: ``Maps((B,) R, 2, H, W; (B,) R, H, W)``; ``throw_condition``
        (like ``condition``, or None: the same) conditions the throwing head."""
        maps, batched = self._run(heightmap, condition, self._indices(rotations), throw_condition)
        return maps if batched else Maps(maps.grasp_logits[0], maps.throw[0])

    def forward(self, heightmap: torch.Tensor, condition: float | torch.Tensor,
                rotations: int | Sequence[int] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """All requested rotations in one batch.

        heightmap: ``(4, H, W)`` or ``(B, 4, H, W)``, normalised. condition: a float or ``(B,)``
        (v-hat in m/s, or d in m for Regression). rotations: None (all ``num_rotations``), a count n (indices
        0..n-1) or a list of indices; index r is the gripper angle r * rotation_span / num_rotations.
        Returns ``(grasp_prob, throw_out)``, each ``(R, H, W)`` (``(B, R, H, W)`` for batched input);
        ``grasp_prob`` in [0, 1]. Entry ``[k, i, j]`` is the grasp centred on heightmap pixel (i, j) with
        the fingers closing along ``(cos a, sin a)``, ``a = model.angles(rotations)[k]`` (rad, +x towards +y).
        """
        maps = self.forward_maps(heightmap, condition, rotations)
        return maps.grasp_prob, maps.throw

    def forward_rotation(self, heightmap: torch.Tensor, condition: float | torch.Tensor,
                         rotation_index: int, throw_condition: float | torch.Tensor | None = None) -> Maps:
        """One rotation (for training on the executed one, with gradients).

        Returns ``Maps(grasp_logits (2, H, W), throw (H, W))`` (``(B, 2, H, W)``, ``(B, H, W)`` for batched
        input). Take the loss at the executed pixel only, e.g.
        ``F.cross_entropy(m.grasp_logits[:, i, j][None], y)`` and ``F.smooth_l1_loss(m.throw[i, j], target)``.
        ``throw_condition``: the throwing head's scalar(s), if not ``condition``.
        """
        maps, batched = self._run(heightmap, condition, self._indices([rotation_index]), throw_condition)
        logits, throw = maps.grasp_logits[:, 0], maps.throw[:, 0]
        return Maps(logits, throw) if batched else Maps(logits[0], throw[0])


def xavier_init(module: nn.Module) -> None:
    """Xavier (Glorot) uniform weights and zero biases for every convolution; BN scale 1, shift 0."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


def parameter_count(model: nn.Module, trainable_only: bool = True) -> int:
    """Number of (trainable) parameters; batch-norm running statistics are buffers, not counted."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)


def build_model(device: torch.device | str | None = None, width: float | None = None, seed: int | None = None,
                **config: object) -> TossingNet:
    """A ``TossingNet`` on ``device`` at ``width`` (default: ``default_width(device)``), seeded if ``seed`` is given."""
    dev = torch.device(device) if device is not None else torch.device("cpu")
    cfg = ModelConfig(width=default_width(dev) if width is None else width, **config)  # type: ignore[arg-type]
    if seed is not None:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            model = TossingNet(cfg)
    else:
        model = TossingNet(cfg)
    return model.to(dev)
